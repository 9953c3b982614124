"""Recording as its own wing: MCAP files of ``vdamp/**``, written, read, repaired and replayed.

=====================  ======================================================================
module                 holds
=====================  ======================================================================
``format``             the MCAP record layouts, vdamp's metadata names, errors, record types
``writer``             :class:`RecordingWriter`: crash-safe files, a chunk every 0.5 s
``reader``             :func:`open_recording` and :class:`Recording` (whole or cut short)
``scanner``            the damaged-file scanner: what was lost, and what is still readable
``inflate``            chunk decompression within the caps of :mod:`vdamp_dash.limits`
``repair``             :func:`repair` (a fixed copy) and the commands' note on a damaged file
``session``            the estimator parameters and state a recording says were in use
``arrays``             a device's samples and estimates as arrays (``vdamp report``, ``identify``)
``reestimate``         :class:`Reestimator`: the estimator service re-run on recorded messages
``estimate_mcap``      ``vdamp estimate REC.mcap -o OUT.csv``
``recorder``           ``vdamp record`` and :class:`Recorder`: ``vdamp/**`` to MCAP
``catalogue``          the recordings folder and uploads, for the dashboard's session browser
``player``             :class:`ReplayController`: a recording republished on Zenoh
``replay_cmd``         ``vdamp replay``
=====================  ======================================================================

Nothing is imported here: ``import vdamp_dash.recording.reader`` loads what reading needs only.
"""
