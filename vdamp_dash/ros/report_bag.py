"""``vdamp report BAG --topic T -o DIR`` (``vdamp identify BAG``: :mod:`vdamp_dash.ros.identify_bag`).

The bag's joint arrays (:func:`vdamp_dash.ros.estimate.load`) become the
:class:`vdamp_dash.recording.arrays.SampleArrays` of one "device" named after the topic, and
their estimate (the estimator run on them as ``vdamp estimate BAG`` runs it) the
:class:`vdamp_dash.recording.arrays.EstimateArrays`; the report's own functions
(``summarise``, ``figures``, ``write_summary``, called by :func:`vdamp_dash.report.run` on
what :func:`prepare` returns) do the rest, as for a recording. A JointState has
no normal force and no reference damping, so the figures and columns that need them say so.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass

import numpy as np

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash.errors import CliError, os_message
from vdamp_dash.estimator_flags import params_from_args
from vdamp_dash.recording.arrays import EstimateArrays, SampleArrays
from vdamp_dash.ros.bag import JointArrays
from vdamp_dash.ros.estimate import load


def device_name(topic: str) -> str:
    """The name a topic's joints get in the report's files: ``/robot/joint_states`` ->
    ``robot_joint_states``."""
    return topic.strip("/").replace("/", "_") or "joint_states"


def sample_arrays(a: JointArrays) -> SampleArrays:
    return SampleArrays(a.t, a.seq, a.stamp_ns, a.position, a.velocity, a.torque, {})


def estimate_arrays(a: JointArrays, params: EstimatorParams) -> EstimateArrays:
    """The estimate of every message of ``a`` (one run of the estimator over all of them)."""
    out = DampingEstimator(params, joints=a.joints).run(a.velocity, a.torque)
    return EstimateArrays(
        a.t,
        a.seq,
        a.stamp_ns,
        out.damping,
        out.torque_est,
        out.forgetting,
        out.weights,
        out.damping_std,
        out.updated,
        np.zeros(a.t.size, dtype=np.int64),
        out.error,
    )


@dataclass
class BagReport:
    """What ``vdamp report BAG`` reports on: one "device" (the topic) and its joints."""

    device: str
    names: list[str]
    samples: SampleArrays
    est: EstimateArrays

    def footer(self, figures: int, out_dir: str) -> str:
        return (
            "joints: "
            + ", ".join(f"{j} = {n}" for j, n in enumerate(self.names))
            + f"\nwrote {figures} figures, summary.csv and summary.md to {out_dir}"
        )


def prepare(args: argparse.Namespace) -> BagReport:
    """``vdamp report BAG --topic T -o DIR``: the flags checked, the bag read and estimated, the
    folder made; :func:`vdamp_dash.report.run` then writes the figures and the summary."""
    for flag in ("device", "csv", "joint"):
        if getattr(args, flag, None):
            raise CliError(f"--{flag}: for vdamp recordings; a ROS 2 bag is read by --topic")
    try:
        params = params_from_args(args)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    a = load(args, args.file, progress=not args.no_progress)
    if os.path.exists(args.output) and not os.path.isdir(args.output):
        raise CliError(f"-o {args.output}: is a file; -o names the folder to write to")
    try:
        os.makedirs(args.output, exist_ok=True)
    except OSError as exc:
        raise CliError(f"-o {os_message(exc, args.output)}") from None
    for note in a.notes():
        print(f"note: {note}", file=sys.stderr)
    return BagReport(device_name(args.topic), a.names, sample_arrays(a), estimate_arrays(a, params))
