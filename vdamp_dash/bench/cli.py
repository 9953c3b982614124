"""``vdamp bench NAME``: dispatch to the benchmark modules of this package."""

from __future__ import annotations

import argparse
import importlib

BENCHES = {
    "paper": ("vdamp_dash.bench.paper", "reproduce the paper's experiments on the simulator"),
    "speed": ("vdamp_dash.bench.speed", "estimator throughput against padasip's FilterRLS"),
    "soak": ("vdamp_dash.bench.speed", "24 h at 1 kHz through the robust estimator"),
    "pipeline": ("vdamp_dash.bench.pipeline", "sim -> estimator over Zenoh: loss, latency, CPU"),
    "dash": ("vdamp_dash.bench.dash", "the demo with one browser tab: CPU and refresh rate"),
    "record": ("vdamp_dash.bench.record", "recording at 1 kHz and replay with re-estimation"),
    "ros": ("vdamp_dash.bench.ros", "ROS 2 JointState decoding: rosbags, vdamp, vectorised"),
    "wire": ("vdamp_dash.bench.wire", "decode and encode one message of each kind, old vs new"),
    "control": ("vdamp_dash.bench.control", "damping control, open vs closed loop, held-out rigs"),
}

#: the one-line summary of ``vdamp --help`` and ``vdamp bench --help``, from :data:`BENCHES`
HELP = "benchmarks: " + ", ".join(BENCHES)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="bench", metavar="NAME", required=True)
    for name, (modname, help_) in BENCHES.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_bench_module=modname, _bench_name=name)
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:
            if exc.name != modname:
                raise
            p.set_defaults(_bench_missing=True)
            continue
        adder = getattr(mod, f"add_{name}_arguments", None) or getattr(mod, "add_arguments", None)
        if adder:
            adder(p)


def run(args: argparse.Namespace) -> int:
    if getattr(args, "_bench_missing", False):
        print(f"vdamp bench {args._bench_name}: not available in this version")
        return 2
    mod = importlib.import_module(args._bench_module)
    runner = getattr(mod, f"run_{args._bench_name}", None) or mod.run
    return int(runner(args) or 0)
