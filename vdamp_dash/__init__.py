"""vdamp: live damping estimation for variable impedance actuators.

The package ``vdamp_dash`` holds the I/O shells (Zenoh services, the viser dashboard, MCAP
recording, the ``vdamp`` command line) around the two numpy cores, ``estimator`` and ``sim``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("vdamp")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+local"
