"""``vdamp bench ros``: how fast ROS 2 JointStates are read, in messages per second.

The same CDR payloads (a robot's ``/joint_states``: one layout, ``--joints`` names) decoded by
``rosbags``' deserializer one by one, by :func:`vdamp_dash.ros.cdr.decode_joint_state` one by
one, and by the vectorised :func:`vdamp_dash.ros.cdr.decode_joint_states`; then a whole bag
(a rosbag2 folder, MCAP with zstd chunks, written by rosbags) read into arrays by
:func:`vdamp_dash.ros.bag.read_joint_states`. Needs ``vdamp[ros]``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--messages",
        type=int,
        default=200_000,
        help="JointState messages to decode (default 200000)",
    )
    parser.add_argument("--joints", type=int, default=6, help="joints per message (default 6)")
    parser.add_argument("--repeats", type=int, default=3, help="best of N runs (default 3)")


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def run(args: argparse.Namespace) -> int:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    from vdamp_dash.ros import cdr
    from vdamp_dash.ros.bag import read_joint_states

    n, J = args.messages, args.joints
    names = [f"joint_{j}" for j in range(J)]
    rng = np.random.default_rng(0)
    vals = rng.standard_normal((n, 3, J))
    payloads = [
        cdr.encode_joint_state(1_700_000_000_000_000_000 + k * 1_000_000, names, *vals[k])
        for k in range(n)
    ]
    ts = get_typestore(Stores.ROS2_JAZZY)
    typ = "sensor_msgs/msg/JointState"
    few = payloads[: min(n, 20_000)]
    rows = [
        ("rosbags deserialize_cdr, one by one", len(few), _best(lambda: [ts.deserialize_cdr(p, typ) for p in few], args.repeats)),
        ("vdamp decode_joint_state, one by one", len(few), _best(lambda: [cdr.decode_joint_state(p) for p in few], args.repeats)),
        ("vdamp decode_joint_states, vectorised", n, _best(lambda: cdr.decode_joint_states(payloads, names), args.repeats)),
    ]  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bag")
        writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            conn = writer.add_connection("/joint_states", typ, typestore=ts)
            for k, p in enumerate(payloads):
                writer.write(conn, 1_700_000_000_000_000_000 + k * 1_000_000, p)
        rows.append(
            (
                "read_joint_states of a bag (MCAP zstd)",
                n,
                _best(lambda: read_joint_states(path, "/joint_states"), args.repeats),
            )
        )
    print(
        f"vdamp bench ros: sensor_msgs/JointState with {J} joints, best of {args.repeats}, "
        f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}"
    )
    print(f"{'decoder':<42} {'messages':>9} {'messages/s':>12}")
    for what, count, s in rows:
        print(f"{what:<42} {count:>9,} {count / s:>12,.0f}")
    return 0
