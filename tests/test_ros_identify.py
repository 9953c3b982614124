"""``vdamp identify BAG --topic T --normal-force-topic F``: the friction model from a ROS 2 bag
written by rosbags, against the same samples given as a vdamp recording with normal_force."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from tests.ros_bags import (  # noqa: E402
    Msg,
    Typed,
    float64,
    float64_multi_array,
    typestore,
    write_bag,
)
from vdamp_dash import cli, identify_cmd, wire  # noqa: E402
from vdamp_dash.recording.arrays import load_samples  # noqa: E402
from vdamp_dash.recording.reader import open_recording  # noqa: E402
from vdamp_dash.recording.writer import RecordingWriter  # noqa: E402
from vdamp_dash.ros import force, identify_bag  # noqa: E402

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
PARAMS = (0.0969, 0.003253, 0.4218, 0.01416)  # C_p, C_a, mu_p, mu_a (Table I)
LEVELS = (0.0, 55.0, 135.0)
N = 800  # samples per level, 1 kHz
FORCE_TOPIC = "/damper/normal_force"
#: the force messages left out (a gap in the force topic: later samples' latest force is stale)
GAP = range(100, 130)  # force messages 100..129: 1.0 s to 1.3 s
NAN_AT = (7, 200)  # force messages whose value is NaN


def _tau(force_n: float, v: float, noise: float) -> float:
    C_p, C_a, mu_p, mu_a = PARAMS
    return (C_p + C_a * force_n) * v + (mu_p + mu_a * force_n) * np.sign(v) + noise


def rig(stamp0: int = T0):
    """JointStates of j1 at 1 kHz (stamps from ``stamp0``, logged 0.3 ms after T0 + k ms),
    torque from eq. 23 at the applied force plus noise; the applied force logged at 100 Hz,
    0.5 ms before its sample, as (log_time, value) pairs, with a gap, two NaNs and the first
    left out (the first samples have none)."""
    rng = np.random.default_rng(7)
    msgs, forces = [], []
    for k in range(len(LEVELS) * N):
        level = LEVELS[k // N]
        v = 1.5 * np.sin(2 * np.pi * (k % N) / 400) + 0.01
        tau = _tau(level, v, 0.002 * rng.standard_normal())
        msgs.append(Msg(stamp0 + k * MS, ["j1"], [0.0], [v], [tau], log_time=T0 + k * MS + MS // 3))
        if k % 10 == 0:
            m = k // 10
            if m not in GAP and m != 0:
                forces.append((T0 + k * MS - MS // 2, np.nan if m in NAN_AT else level))
    return msgs, forces


def latest_within(sample_ns, forces, tol_ns):
    """By hand: each sample's latest finite force at or before it within ``tol_ns``: the value,
    or "before" / "stale"."""
    finite = sorted((t, v) for t, v in forces if np.isfinite(v))
    out = []
    for t in sample_ns:
        best = None
        for ft, fv in finite:
            if ft > t:
                break
            best = (ft, fv)
        if best is None:
            out.append("before")
        elif t - best[0] > tol_ns:
            out.append("stale")
        else:
            out.append(best[1])
    return out


def write_recording(path: Path, msgs, force_of_sample) -> None:
    """The samples that have a force as a vdamp recording of device rig1 with normal_force."""
    clock = [0.0]
    with open(path, "wb") as fh:
        w = RecordingWriter(fh, fsync=False, clock=lambda: clock[0])
        w.start({})
        for k, (m, f) in enumerate(zip(msgs, force_of_sample, strict=True)):
            if isinstance(f, str):
                continue
            s = wire.Sample(
                seq=k,
                stamp_ns=m.stamp_ns,
                position=list(m.position),
                velocity=list(m.velocity),
                torque=list(m.effort),
                normal_force=[f],
            )
            clock[0] = (m.stamp_ns - T0) / 1e9
            w.write(wire.sample_key("rig1"), s.to_json(), m.stamp_ns)
        w.finish()


def parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    identify_cmd.add_arguments(p)
    return p.parse_args(argv)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """The bag (Float64 force topic, and the same forces as a Float64MultiArray's data[1]), the
    equivalent recording, and the hand-aligned forces."""
    root = tmp_path_factory.mktemp("ident")
    msgs, forces = rig()
    typed = [Typed(FORCE_TOPIC, force.FLOAT64, t, float64(v)) for t, v in forces]
    typed += [
        Typed("/damper/forces", force.FLOAT64_MULTI_ARRAY, t, float64_multi_array([-1.0, v]))
        for t, v in forces
    ]
    typed.append(Typed("/rosout_text", "std_msgs/msg/String", T0, lambda ts: _string(ts)))
    bag = write_bag(root / "bag", msgs, typed=typed)
    aligned = latest_within([m.stamp_ns for m in msgs], forces, 50 * MS)
    rec = root / "same.mcap"
    write_recording(rec, msgs, aligned)
    return bag, rec, msgs, forces, aligned


def _string(ts):
    return ts.types["std_msgs/msg/String"](data="hello")


BASE = ["--topic", "/joint_states", "--no-progress"]


def test_the_fit_of_a_bag_equals_that_of_the_same_recording(data, capsys):
    bag, rec, _, _, aligned = data
    args = parse([str(bag), *BASE, "--normal-force-topic", FORCE_TOPIC])
    x = identify_bag.friction_inputs(args)
    s = load_samples(open_recording(str(rec)), "rig1")
    kept = [f for f in aligned if not isinstance(f, str)]
    assert x.force.tolist() == kept == s.optional["normal_force"][:, 0].tolist()
    assert x.velocity.tolist() == s.velocity[:, 0].tolist()
    assert x.torque.tolist() == s.torque[:, 0].tolist()
    fit_bag, _ = identify_cmd.fit(args, "bag", x.velocity, x.force, x.torque)
    rec_args = parse([str(rec), "--no-progress"])
    fit_rec, _ = identify_cmd.fit(
        rec_args, "rec", s.velocity[:, 0], s.optional["normal_force"][:, 0], s.torque[:, 0]
    )
    assert fit_bag == fit_rec  # the same numbers, the same fit
    assert (fit_bag.C_p, fit_bag.C_a, fit_bag.mu_p, fit_bag.mu_a) == pytest.approx(PARAMS, rel=0.02)

    # and the command prints the same tables for both
    assert cli.main(["identify", str(bag), *BASE, "--normal-force-topic", FORCE_TOPIC]) == 0
    out_bag = capsys.readouterr().out
    assert cli.main(["identify", str(rec), "--no-progress"]) == 0
    out_rec = capsys.readouterr().out
    first_bag, *tables_bag = out_bag.splitlines()
    first_rec, *tables_rec = out_rec.splitlines()
    assert tables_bag == tables_rec and "Table I: parameters" in tables_bag
    assert (
        first_bag
        == f"Friction model (eq. 23) of /joint_states joint j1: {len(kept):,} samples of bag"
    )
    assert (
        first_rec == f"Friction model (eq. 23) of rig1 joint 0: {len(kept):,} samples of same.mcap"
    )


def test_samples_without_a_force_are_skipped_and_counted(data, capsys):
    bag, _, msgs, forces, aligned = data
    before, stale = aligned.count("before"), aligned.count("stale")
    assert before == 10 and stale > 200  # before the first force, and late in the gap
    args = parse([str(bag), *BASE, "--normal-force-topic", FORCE_TOPIC])
    x = identify_bag.friction_inputs(args)
    assert sum(x.skipped.values()) == before + stale
    assert x.series.skipped == {"data: nan": len(NAN_AT)}
    assert cli.main(["identify", str(bag), *BASE, "--normal-force-topic", FORCE_TOPIC]) == 0
    err = capsys.readouterr().err
    assert (
        f"note: normal force: skipped 2 of {len(forces):,} messages of {FORCE_TOPIC}: "
        "data: nan (2)" in err
    ), err
    assert (
        f"note: skipped {before + stale:,} of {len(msgs):,} samples without a force: "
        f"normal force: the latest is more than 0.05 s before the sample "
        f"(--normal-force-tolerance) ({stale:,}); normal force: none at or before the sample "
        f"({FORCE_TOPIC}, by log time) (10)" in err
    ), err

    # a tolerance longer than the gap keeps the samples late in it (the NaN messages' samples
    # take the force before them)
    args = parse([str(bag), *BASE, "--normal-force-topic", FORCE_TOPIC])
    args.normal_force_tolerance = 0.5
    x = identify_bag.friction_inputs(args)
    assert x.force.size == len(msgs) - 10
    assert x.force.tolist() == [
        f for f in latest_within([m.stamp_ns for m in msgs], forces, 500 * MS) if f != "before"
    ]


def test_a_float64_multi_array_element_gives_the_same_force(data):
    bag, *_ = data
    one = identify_bag.friction_inputs(
        parse([str(bag), *BASE, "--normal-force-topic", FORCE_TOPIC])
    )
    arr = identify_bag.friction_inputs(
        parse(
            [str(bag), *BASE, "--normal-force-topic", "/damper/forces", "--normal-force-index", "1"]
        )
    )
    assert arr.force.tolist() == one.force.tolist()
    assert arr.velocity.tolist() == one.velocity.tolist()
    assert arr.series.skipped == {"data[1]: nan": len(NAN_AT)}


def test_a_pseudo_joint_on_joint_states_gives_the_force(tmp_path, capsys):
    """ros2_control's pattern: the damper as one more joint of /joint_states whose effort is the
    normal force (its velocity NaN: it has no such interface)."""
    msgs, _ = rig()
    both = []
    for k, m in enumerate(msgs):
        level = LEVELS[k // N] if k != 1000 else np.nan  # one message without a force
        both.append(
            Msg(
                m.stamp_ns,
                ["damper", "j1"],
                [0.0, 0.0],
                [np.nan, m.velocity[0]],
                [level, m.effort[0]],
                log_time=m.log_time,
            )
        )
    bag = write_bag(tmp_path / "pseudo", both)
    flags = ["--normal-force-topic", "/joint_states", "--normal-force-joint", "damper"]
    flags += ["--normal-force-tolerance", "0"]
    x = identify_bag.friction_inputs(parse([str(bag), *BASE, *flags]))
    assert x.joint == "j1"  # the first joint that is not the force's
    aligned = [b.effort[0] if k != 1000 else "stale" for k, b in enumerate(both)]
    rec = tmp_path / "same.mcap"
    write_recording(rec, msgs, aligned)
    s = load_samples(open_recording(str(rec)), "rig1")
    assert x.force.tolist() == s.optional["normal_force"][:, 0].tolist()
    assert x.torque.tolist() == s.torque[:, 0].tolist()
    assert x.series.skipped == {"effort: nan for joint 'damper'": 1}
    assert x.skipped == {
        "normal force: the latest is more than 0 s before the sample (--normal-force-tolerance)": 1
    }
    args = parse([str(bag), *BASE, *flags])
    fit_bag, _ = identify_cmd.fit(args, "bag", x.velocity, x.force, x.torque)
    fit_rec, _ = identify_cmd.fit(
        args, "rec", s.velocity[:, 0], s.optional["normal_force"][:, 0], s.torque[:, 0]
    )
    assert fit_bag == fit_rec

    assert cli.main(["identify", str(bag), *BASE, *flags, "--joint", "damper"]) == 2
    assert "--joint damper: is the normal force's joint" in capsys.readouterr().err
    assert cli.main(["identify", str(bag), *BASE, *flags, "--joint", "1"]) == 0  # j1 by index
    assert "of /joint_states joint j1:" in capsys.readouterr().out


def test_without_a_force_source_the_refusal_names_the_flag(data, capsys):
    bag, *_ = data
    assert cli.main(["identify", str(bag), *BASE]) == 2
    err = capsys.readouterr().err
    assert "a JointState carries no normal force" in err
    assert "--normal-force-topic TOPIC: a std_msgs/msg/Float64" in err
    assert "--normal-force-index N" in err and "--normal-force-joint NAME" in err
    assert (
        "(topics of those types in this bag: /damper/forces (std_msgs/msg/Float64MultiArray), "
        f"{FORCE_TOPIC} (std_msgs/msg/Float64))" in err
    ), err


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--normal-force-topic", "/nope"], "no topic /nope (--normal-force-topic); its topics: "),
        (
            ["--normal-force-topic", "/rosout_text"],
            "topic /rosout_text (--normal-force-topic) is std_msgs/msg/String, not "
            "std_msgs/msg/Float64 or std_msgs/msg/Float64MultiArray or sensor_msgs/msg/JointState"
            " (its topics: ",
        ),
        (
            ["--normal-force-topic", "/joint_states"],
            "a sensor_msgs/msg/JointState; name the joint whose effort is the normal force with "
            "--normal-force-joint NAME",
        ),
        (
            ["--normal-force-topic", FORCE_TOPIC, "--normal-force-index", "0"],
            "--normal-force-index: for a std_msgs/msg/Float64MultiArray; /damper/normal_force is "
            "std_msgs/msg/Float64",
        ),
        (
            ["--normal-force-topic", "/damper/forces", "--normal-force-index", "2"],
            "/damper/forces (--normal-force-topic) has no usable normal force in its 209 "
            "messages; normal force: skipped 209 of 209 messages of /damper/forces: data: 2 "
            "values, no index 2 (209)",
        ),
        (["--normal-force-index", "1"], "--normal-force-index: needs --normal-force-topic TOPIC"),
        (
            ["--normal-force-topic", FORCE_TOPIC, "--normal-force-tolerance", "-1"],
            "--normal-force-tolerance -1.0: must be a finite time >= 0 s",
        ),
        (
            ["--normal-force-topic", FORCE_TOPIC, "--joint", "j9"],
            "--joint j9: no such joint in ",
        ),
    ],
)
def test_a_force_topic_that_does_not_fit_is_refused(data, capsys, flags, message):
    bag, *_ = data
    assert cli.main(["identify", str(bag), *BASE, *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and message in err, err
    if "its topics: " in message:
        assert (
            f"{FORCE_TOPIC} (std_msgs/msg/Float64, 209 messages), /joint_states "
            "(sensor_msgs/msg/JointState, 2,400 messages), /rosout_text (std_msgs/msg/String, 1 "
            "messages)" in err
        ), err


def test_a_force_on_another_clock_is_named_and_aligned_by_log_time(tmp_path, capsys, data):
    """JointStates stamped in sim time (from 100 s), the Float64 force (no header) by log time:
    no sample has a force in the default alignment; --normal-force-clock log aligns both by
    their log time, which here picks the same forces as the stamps of the first bag did."""
    msgs, forces = rig(stamp0=100 * 10**9)
    typed = [Typed(FORCE_TOPIC, force.FLOAT64, t, float64(v)) for t, v in forces]
    bag = write_bag(tmp_path / "sim", msgs, typed=typed)
    flags = [*BASE, "--normal-force-topic", FORCE_TOPIC]
    assert cli.main(["identify", str(bag), *flags]) == 2
    err = capsys.readouterr().err
    assert (
        "no sample of /joint_states has a normal force of /damper/normal_force at or before it "
        "within --normal-force-tolerance 0.05 s: the samples' times (header.stamp, log time "
        "where zero) span 100.000 to 102.399 s, the forces' (log time) "
        f"{forces[0][0] / 1e9:.3f} to {forces[-1][0] / 1e9:.3f} s; if the two are on different "
        "clocks, --normal-force-clock log aligns both by their log time" in err
    ), err
    x = identify_bag.friction_inputs(parse([str(bag), *flags, "--normal-force-clock", "log"]))
    first = identify_bag.friction_inputs(parse([str(data[0]), *flags]))
    assert x.force.tolist() == first.force.tolist()
    assert x.torque.tolist() == first.torque.tolist()


def test_force_flags_are_for_bags(data, capsys):
    _, rec, *_ = data
    assert cli.main(["identify", str(rec), "--normal-force-topic", FORCE_TOPIC]) == 2
    assert "--normal-force-topic: for ROS 2 bags" in capsys.readouterr().err
    assert cli.main(["identify", str(rec), "--joint", "j1"]) == 2
    assert "--joint j1: the joints of a vdamp recording are indices" in capsys.readouterr().err


def test_align_is_the_latest_force_at_or_before_within_the_tolerance():
    """Against a hand loop, with repeated and unordered force times (of equal times the last
    logged counts) and NaN forces."""
    rng = np.random.default_rng(11)
    ts = typestore()
    times = rng.integers(0, 200, size=300).tolist()
    values = rng.standard_normal(300)
    values[rng.integers(0, 300, size=20)] = np.nan
    payloads = [
        bytes(ts.serialize_cdr(float64(float(v))(ts), force.FLOAT64)) for v in values.tolist()
    ]
    src = force.ForceSource("/f", tolerance_s=7e-9)
    series = force.force_series(src, force.FLOAT64, payloads, times)
    samples = rng.integers(-10, 220, size=500)
    got = force.align(samples, series, src.tolerance_ns)
    for k, t in enumerate(samples.tolist()):
        best = None
        for ft, fv in zip(times, values.tolist(), strict=True):  # the last logged of equal times
            if np.isfinite(fv) and ft <= t and (best is None or ft >= best[0]):
                best = (ft, fv)
        if best is None or t - best[0] > 7:
            assert not got.ok[k] and np.isnan(got.force[k])
        else:
            assert got.ok[k] and got.force[k] == best[1]
    assert sum(got.skipped.values()) == int((~got.ok).sum()) > 0


def test_a_sqlite3_bag_gives_the_same_inputs(tmp_path, data):
    """Humble's default storage: the same messages in a .db3 give the same arrays."""
    msgs, forces = rig()
    typed = [Typed(FORCE_TOPIC, force.FLOAT64, t, float64(v)) for t, v in forces]
    db3 = write_bag(tmp_path / "db3", msgs, storage="sqlite3", typed=typed)
    flags = [*BASE, "--normal-force-topic", FORCE_TOPIC]
    x = identify_bag.friction_inputs(parse([str(db3), *flags]))
    first = identify_bag.friction_inputs(parse([str(data[0]), *flags]))
    for name in ("t", "velocity", "force", "torque"):
        assert getattr(x, name).tolist() == getattr(first, name).tolist()
    assert x.skipped == first.skipped and x.series.skipped == first.series.skipped
