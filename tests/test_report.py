"""Offline analysis of recordings: vdamp report, vdamp identify, vdamp estimate REC.mcap, and what
every command that reads a recording says about a damaged or wrong file."""

from __future__ import annotations

import csv
import json
import os
import re

import numpy as np
import pytest

from estimator import damping_error_stats, nrmse
from tests.test_record_fixtures import T0, session_messages, write_session
from vdamp_dash import cli, mcap_io, wire
from vdamp_dash.mcap_estimate import load_estimates, load_samples
from vdamp_dash.report import flatten, trend_line


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("report") / "session.mcap"
    s = session_messages(
        duration=3.0, joints=2, seed=2, record_from=0.5, configs={1.5: wire.Config({"rho": 500.0})}
    )
    write_session(path, s)
    return path, s


def read_csv(path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


# --------------------------------------------------------------------------------------------
# vdamp report
# --------------------------------------------------------------------------------------------


def test_report_writes_figures_and_a_summary_of_the_right_numbers(recording, tmp_path, capsys):
    path, _ = recording
    out = tmp_path / "out"
    assert cli.main(["report", str(path), "-o", str(out), "--no-progress", "--joint", "1"]) == 0
    printed = capsys.readouterr().out
    assert cli.main(["report", str(path), "-o", str(out), "--no-figures"]) == 0
    for j in (1,):
        for fig in (
            "fig5_torque_velocity",
            "fig6_force_velocity",
            "fig7_torque",
            "fig8_coefficients",
            "fig9_damping",
            "fig10_damping_error",
        ):
            png = out / f"rig1_j{j}_{fig}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    rows = read_csv(out / "summary.csv")
    assert [(r["device"], r["joint"]) for r in rows] == [("rig1", "0"), ("rig1", "1")]
    assert "| rig1 | 1 |" in printed and (out / "summary.md").read_text().startswith("| device")
    with mcap_io.open_recording(path) as rec:
        smp, est = load_samples(rec, "rig1"), load_estimates(rec, "rig1")
    for j, row in enumerate(rows):
        # independently: samples and estimates pair by seq (all recorded here, in order)
        assert np.array_equal(smp.seq, est.seq)
        tau, tau_hat = smp.torque[:, j], est.torque_est[:, j]
        assert float(row["torque_nrmse_pct"]) == pytest.approx(nrmse(tau, tau_hat), rel=1e-12)
        mask = (np.abs(smp.velocity[:, j]) >= 0.05) & ~smp.optional["saturated"][:, j]
        want = damping_error_stats(est.damping[:, j], smp.optional["damping_ref"][:, j], mask)
        assert float(row["damping_err_median_pct"]) == pytest.approx(want["median"], rel=1e-12)
        assert float(row["damping_err_p95_pct"]) == pytest.approx(want["p95"], rel=1e-12)
        assert float(row["damping_err_max_pct"]) == pytest.approx(want["max"], rel=1e-12)
        assert int(row["damping_err_count"]) == want["count"]
        slope = np.polyfit(smp.velocity[:, j], smp.torque[:, j], 1)[0]
        assert float(row["overall_damping"]) == pytest.approx(slope, rel=1e-9)
        assert row["samples"] == "2500" and row["estimates"] == "recorded"


def test_trend_line_recovers_a_line():
    v = np.linspace(-2, 2, 101)
    d, c, err = trend_line(v, 3.0 * v + 0.5)
    assert (d, c) == pytest.approx((3.0, 0.5)) and err == pytest.approx(0.0, abs=1e-12)


def test_report_reestimates_a_recording_without_estimates(recording, tmp_path):
    path, s = recording
    only = tmp_path / "samples.mcap"
    s2 = type(s)([m for m in s.messages if not m[0].endswith("/estimate")], s.snapshot)
    write_session(only, s2)
    out = tmp_path / "out"
    assert cli.main(["report", str(only), "-o", str(out), "--no-figures", "--joint", "1"]) == 0
    rows = read_csv(out / "summary.csv")
    assert len(rows) == 1 and rows[0]["estimates"] == "re-estimated"
    full = tmp_path / "full"
    assert cli.main(["report", str(path), "-o", str(full), "--no-figures", "--joint", "1"]) == 0
    # without estimates, configs apply where recorded: close to, not exactly, the recorded
    a, b = (
        float(rows[0]["torque_nrmse_pct"]),
        float(read_csv(full / "summary.csv")[0]["torque_nrmse_pct"]),
    )
    assert a == pytest.approx(b, rel=0.05)


def test_csv_export_flattens_arrays(recording, tmp_path):
    path, s = recording
    out = tmp_path / "csv"
    argv = [
        "report",
        str(path),
        "-o",
        str(out),
        "--no-figures",
        "--csv",
        "sample",
        "--csv",
        "vdamp/rig1/estimator/config",
        "--csv",
        "status",
    ]
    assert cli.main(argv) == 0
    rows = read_csv(out / "vdamp_rig1_sample.csv")
    assert len(rows) == sum(1 for t, _, _ in s.messages if t == "vdamp/rig1/sample")
    first = json.loads(next(d for t, d, _ in s.messages if t == "vdamp/rig1/sample"))
    assert float(rows[0]["velocity_1"]) == first["velocity"][1]
    assert rows[0]["saturated_0"] in ("0", "1") and int(rows[0]["log_time_ns"]) > T0
    cfg = read_csv(out / "vdamp_rig1_estimator_config.csv")
    assert cfg[0]["rho"] == "500.0"
    assert "counts_received" in read_csv(out / "vdamp_rig1_status.csv")[0]
    assert flatten({"w": [[1, 2], [3, 4]], "c": {"a": True}}) == {
        "w_0_0": 1,
        "w_0_1": 2,
        "w_1_0": 3,
        "w_1_1": 4,
        "c_a": 1,
    }


def test_csv_all_and_unknown_topic(recording, tmp_path, capsys):
    path, _ = recording
    out = tmp_path / "all"
    assert cli.main(["report", str(path), "-o", str(out), "--no-figures", "--csv", "all"]) == 0
    names = sorted(p.name for p in out.glob("vdamp_*.csv"))
    assert names == [
        "vdamp_rig1_estimate.csv",
        "vdamp_rig1_estimator_config.csv",
        "vdamp_rig1_reference.csv",
        "vdamp_rig1_sample.csv",
        "vdamp_rig1_status.csv",
    ]
    assert cli.main(["report", str(path), "-o", str(out), "--csv", "vdamp/x/sample"]) == 2
    assert "no such topic" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# vdamp identify
# --------------------------------------------------------------------------------------------


def constant_force_recording(path, params=(0.0969, 0.003253, 0.4218, 0.01416)):
    """Samples of eq. 23 exactly, at three constant normal forces, moving both ways."""
    C_p, C_a, mu_p, mu_a = params
    t = [0.0]
    with open(path, "wb") as fh:
        w = mcap_io.RecordingWriter(fh, fsync=False, clock=lambda: t[0])
        w.start({})
        k = 0
        for force in (0.0, 55.0, 135.0):
            for i in range(800):
                v = 1.5 * np.sin(2 * np.pi * i / 400) + 0.01
                tau = (C_p + C_a * force) * v + (mu_p + mu_a * force) * np.sign(v)
                s = wire.Sample(
                    seq=k,
                    stamp_ns=T0 + k * 10**6,
                    position=[0.0],
                    velocity=[v],
                    torque=[tau],
                    normal_force=[force],
                )
                t[0] = k / 1000
                w.write(wire.sample_key("rig1"), s.to_json(), T0 + k * 10**6)
                k += 1
        w.finish()


def test_identify_recovers_the_friction_parameters(tmp_path, capsys):
    path = tmp_path / "ident.mcap"
    constant_force_recording(path)
    assert cli.main(["identify", str(path), "--no-progress"]) == 0
    out = capsys.readouterr().out
    table = {
        line.split("|")[1].strip(): float(line.split("|")[2])
        for line in out.splitlines()
        if line.startswith("| ") and line.split("|")[1].strip() in ("C_p", "C_a", "mu_p", "mu_a")
    }
    assert table == pytest.approx(
        {"C_p": 0.0969, "C_a": 0.003253, "mu_p": 0.4218, "mu_a": 0.01416}, rel=1e-5
    )
    levels = [
        line.split("|")[1].strip()
        for line in out.splitlines()
        if line.startswith("|")
        and "." in line.split("|")[1]
        and line.split("|")[1].strip()[0].isdigit()
    ]
    assert levels == ["0.0", "55.0", "135.0"]


def test_identify_without_normal_force_is_a_clear_error(recording, tmp_path, capsys):
    path = tmp_path / "noforce.mcap"
    with open(path, "wb") as fh:
        w = mcap_io.RecordingWriter(fh, fsync=False)
        w.start({})
        for k in range(20):
            s = wire.Sample(seq=k, stamp_ns=k, position=[0.0], velocity=[1.0], torque=[1.0])
            w.write(wire.sample_key("d"), s.to_json(), T0 + k)
        w.finish()
    assert cli.main(["identify", str(path)]) == 2
    assert "no normal_force" in capsys.readouterr().err
    rec_path, _ = recording
    assert cli.main(["identify", str(rec_path), "--device", "nope"]) == 2
    assert "--device nope" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# vdamp estimate REC.mcap
# --------------------------------------------------------------------------------------------


def test_estimate_of_a_recording_reproduces_its_estimates(recording, tmp_path, capsys):
    path, _ = recording
    out = tmp_path / "est.csv"
    assert cli.main(["estimate", str(path), "-o", str(out), "--no-progress"]) == 0
    assert "recorded parameters and state" in capsys.readouterr().err
    rows = read_csv(out)
    with mcap_io.open_recording(path) as rec:
        est = load_estimates(rec, "rig1")
    assert len(rows) == est.seq.size
    assert [int(r["seq"]) for r in rows] == est.seq.tolist()
    got = np.array([[float(r["damping_0"]), float(r["damping_1"])] for r in rows])
    np.testing.assert_allclose(got, est.damping, rtol=1e-9)
    assert {
        "t",
        "stamp_ns",
        "velocity_0",
        "torque_1",
        "normal_force_0",
        "w1_1",
        "updated_0",
    } <= set(rows[0])


def test_estimate_with_flags_starts_fresh(recording, tmp_path, capsys):
    path, _ = recording
    out = tmp_path / "est.csv"
    assert cli.main(["estimate", str(path), "-o", str(out), "--lambda-min", "0.99"]) == 0
    assert "given parameters" in capsys.readouterr().err
    assert len(read_csv(out)) == 2500


# --------------------------------------------------------------------------------------------
# Every command on damaged or wrong files
# --------------------------------------------------------------------------------------------


def commands(path, tmp_path):
    return {
        "report": ["report", str(path), "-o", str(tmp_path / "r"), "--no-progress", "--no-figures"],
        "identify": ["identify", str(path), "--no-progress"],
        "estimate": ["estimate", str(path), "-o", str(tmp_path / "e.csv"), "--no-progress"],
        "replay": ["replay", str(path), "--speed", "0", "--no-multicast", "--no-progress"],
    }


@pytest.mark.parametrize(
    "content, word",
    [(b"", "empty"), (b"time,velocity\n1,2\n", "not an MCAP file"), (mcap_io.MAGIC, "nothing")],
)
def test_commands_on_files_that_are_not_recordings(tmp_path, capsys, content, word):
    path = tmp_path / "bad.mcap"
    path.write_bytes(content)
    for name, argv in commands(path, tmp_path).items():
        assert cli.main(argv) == 2, name
        err = capsys.readouterr().err
        assert err.startswith("vdamp: error: bad.mcap:") and word in err, (name, err)
        assert "Traceback" not in err


def test_commands_on_a_truncated_recording_say_what_was_lost(recording, tmp_path, capsys):
    path, _ = recording
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    for name, argv in commands(cut, tmp_path).items():
        if name == "replay":
            continue  # needs peers; its reading is the same open_recording
        assert cli.main(argv) == 0, name
        err = capsys.readouterr().err
        assert "not closed properly" in err and "messages up to t=" in err, (name, err)


# --------------------------------------------------------------------------------------------
# Files that cannot be written, and foreign MCAP files (written with the mcap package)
# --------------------------------------------------------------------------------------------


def foreign_recording(path, topics: dict[str, tuple[str, list[bytes]]], shuffle=False) -> None:
    """An MCAP file as another tool writes it: ``topics`` maps a topic to its message encoding
    and payloads (message ``k`` at ``T0 + k`` ms; written in a shuffled order if asked)."""
    from mcap.writer import Writer

    rng = np.random.default_rng(0)
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        for topic, (encoding, payloads) in topics.items():
            cid = w.register_channel(topic=topic, message_encoding=encoding, schema_id=0)
            order = rng.permutation(len(payloads)) if shuffle else range(len(payloads))
            for k in order:
                t = T0 + int(k) * 10**6
                w.add_message(channel_id=cid, log_time=t, publish_time=t, data=payloads[k])
        w.finish()


def sample_payloads(n: int, position: bool = True) -> list[bytes]:
    out = []
    for k in range(n):
        v = float(np.sin(k / 50))
        s = wire.Sample(
            seq=k, stamp_ns=T0 + k * 10**6, position=[0.0], velocity=[v], torque=[0.3 * v]
        )
        obj = json.loads(s.to_json())
        if not position:
            del obj["position"]
        out.append(json.dumps(obj).encode())
    return out


def test_report_says_which_file_it_cannot_write(recording, tmp_path, capsys):
    path, _ = recording
    base = ["report", str(path), "--no-progress", "--joint", "0", "-o"]
    # a figure's file name taken by a folder: the folder check passes, the write fails
    out = tmp_path / "figs"
    (out / "rig1_j0_fig5_torque_velocity.png").mkdir(parents=True)
    assert cli.main([*base, str(out)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.startswith(
        f"vdamp: error: cannot write {out / 'rig1_j0_fig5_torque_velocity.png'}: "
        "is a folder, not a file"
    ), err
    # the summary's
    out = tmp_path / "summary"
    (out / "summary.csv").mkdir(parents=True)
    assert cli.main([*base, str(out), "--no-figures"]) == 2
    err = capsys.readouterr().err
    assert f"cannot write {out / 'summary.csv'}: is a folder, not a file" in err, err


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="needs /dev/full")
def test_report_on_a_full_disk_names_the_file(recording, tmp_path, capsys):
    path, _ = recording
    # /dev/full opens, and every write to it fails with ENOSPC: a full disk
    out = tmp_path / "csv"
    out.mkdir()
    (out / "vdamp_rig1_sample.csv").symlink_to("/dev/full")
    argv = ["report", str(path), "-o", str(out), "--no-figures", "--csv", "all", "--joint", "0"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert (
        f"vdamp: error: cannot write {out / 'vdamp_rig1_sample.csv'}: No space left on device"
    ) in err, err
    assert "Traceback" not in err
    out = tmp_path / "fig"
    out.mkdir()
    (out / "rig1_j0_fig6_force_velocity.png").symlink_to("/dev/full")
    assert cli.main(["report", str(path), "-o", str(out), "--joint", "0", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"{out / 'rig1_j0_fig6_force_velocity.png'}: No space left on device" in err, err


def test_csv_names_of_odd_topics_are_safe_and_distinct(tmp_path, capsys):
    path = tmp_path / "odd.mcap"
    odd = ["a\0b", "a b", "a_b", "t" * 300, "t" * 300 + "u", "..", ""]
    foreign_recording(
        path, {t: ("json", [json.dumps({"k": i}).encode()]) for i, t in enumerate(odd)}
    )
    out = tmp_path / "out"
    assert cli.main(["report", str(path), "-o", str(out), "--csv", "all"]) == 0
    names = sorted(p.name for p in out.glob("*.csv"))
    assert len(names) == len(odd), names
    assert all(re.fullmatch(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,110}\.csv", n) for n in names), names
    got = {read_csv(out / n)[0]["k"] for n in names}
    assert got == {str(i) for i in range(len(odd))}  # one file per topic, none overwritten
    assert "a_b.csv" in names  # a name that needed no change keeps it
    assert "Traceback" not in capsys.readouterr().err


def test_csv_export_leaves_out_a_message_nested_too_deep_with_a_word(tmp_path, capsys):
    """A message deeper than the JSON parser goes (a recorder records whatever is published)
    is left out of the CSV and counted, like one that is not JSON (it was a RecursionError
    traceback)."""
    path = tmp_path / "deep.mcap"
    deep = b'{"k":' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    foreign_recording(path, {"vdamp/x/status": ("json", [b'{"k":1}', deep, b'{"k":2}'])})
    out = tmp_path / "out"
    assert cli.main(["report", str(path), "-o", str(out), "--csv", "all"]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "vdamp/x/status: 1 of its 3 messages are not JSON (message encoding json)" in err
    assert [r["k"] for r in read_csv(out / "vdamp_x_status.csv")] == ["1", "2"]


@pytest.mark.parametrize(
    "encoding, payload, reason",
    [
        ("protobuf", b"\x08\x01\x12\x03abc", "3,000 are not JSON (message encoding protobuf)"),
        ("text", b"seq=1 velocity=0.5", "3,000 are not JSON (message encoding text)"),
        ("cbor", b"\xa1cseq\x01", "3,000 are not JSON (message encoding cbor)"),
        ("json", None, "position: required field of a sample is missing (first of 3,000)"),
    ],
)
def test_commands_say_why_no_sample_of_a_foreign_file_can_be_read(
    tmp_path, capsys, encoding, payload, reason
):
    path = tmp_path / "foreign.mcap"
    payloads = [payload] * 3000 if payload else sample_payloads(3000, position=False)
    foreign_recording(path, {"vdamp/x/sample": (encoding, payloads)})
    want = f"vdamp: error: foreign.mcap: x: none of its 3,000 samples could be read: {reason}"
    for name, argv in commands(path, tmp_path).items():
        if name == "replay":
            continue
        assert cli.main(argv) == 2, name
        err = capsys.readouterr().err
        assert want in err and "Traceback" not in err, (name, err)
    out = tmp_path / "csv"
    argv = ["report", str(path), "-o", str(out), "--no-figures", "--csv", "all"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    if payload:  # said, not exported silently
        assert (
            f"vdamp/x/sample: 3,000 of its 3,000 messages are not JSON "
            f"(message encoding {encoding})"
        ) in err
    assert want in err


def test_report_warns_about_a_device_it_cannot_read_and_reports_the_others(tmp_path, capsys):
    path = tmp_path / "two.mcap"
    foreign_recording(
        path,
        {
            "vdamp/x/sample": ("protobuf", [b"\x08\x01"] * 100),
            "vdamp/y/sample": ("json", sample_payloads(500)),
        },
    )
    out = tmp_path / "out"
    assert cli.main(["report", str(path), "-o", str(out), "--no-figures", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "warning: two.mcap: x: none of its 100 samples could be read: 100 are not JSON" in err
    assert [r["device"] for r in read_csv(out / "summary.csv")] == ["y"]


def test_identify_warns_about_samples_it_cannot_read(tmp_path, capsys):
    path = tmp_path / "some.mcap"
    payloads = sample_payloads(200)
    payloads[10:15] = [b"{}"] * 5
    foreign_recording(path, {"vdamp/x/sample": ("json", payloads)})
    assert cli.main(["identify", str(path), "--no-progress"]) == 2  # no normal_force
    err = capsys.readouterr().err
    assert "x: 5 of its 200 samples could not be read: seq: required field" in err, err


def test_report_duration_of_messages_out_of_log_time_order(tmp_path):
    path = tmp_path / "shuffled.mcap"
    foreign_recording(path, {"vdamp/x/sample": ("json", sample_payloads(3000))}, shuffle=True)
    out = tmp_path / "out"
    assert cli.main(["report", str(path), "-o", str(out), "--no-figures", "--no-progress"]) == 0
    (row,) = read_csv(out / "summary.csv")
    assert float(row["duration_s"]) == pytest.approx(2.999, abs=1e-9)
