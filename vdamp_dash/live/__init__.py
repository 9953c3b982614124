"""The live services: the processes that put the cores on Zenoh, and what they share.

| module | job |
| --- | --- |
| ``zenoh_conf`` | the Zenoh flags of every command, turned into a :class:`zenoh.Config` |
| ``secure`` | ``vdamp secure init``: a certificate authority, a certificate and a config per role |
| ``router`` | ``vdamp router``: a Zenoh router |
| ``service`` | the services' plumbing: signals, ``seq`` tracking, rate-limited logs, status, kernels |
| ``safety`` | the device's safety envelope (sans-IO): what it does with any reference |
| ``publisher`` | the device side of the wire: ``DevicePublisher``, what a driver calls per sample |
| ``sim_service`` | ``vdamp sim``: the simulated rig (:mod:`sim`) as a device on Zenoh |
| ``estimator_service`` | ``vdamp estimator``: the estimator (:mod:`estimator`) for every device |
| ``play_csv`` | ``vdamp play-csv``: a logged CSV streamed as a device, in real time |
| ``demo`` | ``vdamp demo``: simulator, estimator and dashboard in one process |

The modules of the same names directly under :mod:`vdamp_dash` (``vdamp_dash.service``, ...)
are thin shims that re-export these, so that imports of the old paths keep working.
"""
