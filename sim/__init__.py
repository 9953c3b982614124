"""Simulated CompAct variable physical damping actuator (VPDA) rig: a numpy core, no I/O.

The motor is held still and the link moved by a (simulated) hand; a spring and a piezo-actuated
friction damper act in parallel (the paper's Fig. 1a). A damping controller inverts the friction
model (eq. 25) to track a damping reference; the rig reports what its sensors see (12-bit encoder,
noisy torque sensor, differentiated velocity) next to the ground truth.

>>> from sim import Rig, simulate
>>> rig = Rig(joints=2, seed=0, reference={"profile": "eq31"})
>>> s = rig.step()
>>> s.torque.shape
(2,)
>>> simulate(1.0, joints=1, seed=0).torque.shape
(1000, 1)
"""

from sim.excitation import KINDS, Excitation
from sim.friction import desired_force, eq23_torque, gamma
from sim.profiles import (
    D_MAX,
    PROFILES,
    Constant,
    Eq31,
    Profile,
    Ramp,
    Sine,
    Steps,
    as_profile,
    profile_from_dict,
    slew_limit,
)
from sim.rig import TRUE_DAMPING_V_MIN, Rig, RigParams, RigSample, SimResult, simulate
from sim.sensors import Differentiator, encoder_step, quantise

__all__ = [
    "D_MAX",
    "KINDS",
    "PROFILES",
    "TRUE_DAMPING_V_MIN",
    "Constant",
    "Differentiator",
    "Eq31",
    "Excitation",
    "Profile",
    "Ramp",
    "Rig",
    "RigParams",
    "RigSample",
    "SimResult",
    "Sine",
    "Steps",
    "as_profile",
    "desired_force",
    "encoder_step",
    "eq23_torque",
    "gamma",
    "profile_from_dict",
    "quantise",
    "simulate",
    "slew_limit",
]
