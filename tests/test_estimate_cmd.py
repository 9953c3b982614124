"""`vdamp estimate` on good and malformed CSV files."""

from __future__ import annotations

import csv
import os
import stat
import subprocess
import sys
import threading

import numpy as np
import pytest

from estimator import DampingEstimator, EstimatorParams
from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash.cli import main


def write_log(path, T=3000, extra=True):
    t = np.arange(T) / 1000.0
    v = 1.5 * np.sin(2 * np.pi * 0.5 * t) + 0.3
    tau = 3.0 * v + np.random.default_rng(0).normal(0, 0.01, T)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            ["t", "velocity", "torque", "damping_ref", "note"]
            if extra
            else ["t", "velocity", "torque"]
        )
        for a, b, c in zip(t, v, tau, strict=True):
            w.writerow(
                [f"{a:.3f}", repr(float(b)), repr(float(c)), "3.0", "ok"]
                if extra
                else [a, repr(float(b)), repr(float(c))]
            )
    return v, tau


def read_out(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def test_estimate_writes_estimator_output_with_columns_carried_through(tmp_path):
    v, tau = write_log(tmp_path / "in.csv")
    rc = main(
        ["estimate", str(tmp_path / "in.csv"), "-o", str(tmp_path / "out.csv"), "--no-progress"]
    )
    assert rc == 0
    header, rows = read_out(tmp_path / "out.csv")
    assert header[:5] == ["t", "velocity", "torque", "damping_ref", "note"]
    assert header[5:] == [
        "damping",
        "torque_est",
        "forgetting",
        *(f"w{q + 1}" for q in range(EstimatorParams().order)),
        "damping_std",
        "error",
        "updated",
    ]
    assert len(rows) == len(v) and rows[10][4] == "ok"
    expected = DampingEstimator(EstimatorParams()).run(v, tau)
    # every number exactly as computed (they were written to 10 significant digits)
    n_out = 5 + EstimatorParams().order  # the numbers before "updated"
    got = np.array([[float(x) for x in r[5 : 5 + n_out]] for r in rows])
    want = np.column_stack(
        [
            expected.damping,
            expected.torque_est,
            expected.forgetting,
            expected.weights,
            expected.damping_std,
            expected.error,
        ]
    )
    np.testing.assert_array_equal(got, want)


def test_every_param_is_a_flag(tmp_path):
    v, tau = write_log(tmp_path / "in.csv", extra=False)
    out = tmp_path / "out.csv"
    rc = main(
        [
            "estimate",
            str(tmp_path / "in.csv"),
            "-o",
            str(out),
            "--no-progress",
            "--variant",
            "paper",
            "--order",
            "3",
            "--lambda-min",
            "0.97",
            "--lambda-c",
            "0.9",
            "--rho",
            "100",
            "--delta",
            "0.001",
            "--p0",
            "10",
            "--w0",
            "0.5",
            "--sigma0",
            "2",
        ]
    )
    assert rc == 0
    header, rows = read_out(out)
    assert "w3" in header
    p = EstimatorParams(
        variant="paper",
        order=3,
        lambda_min=0.97,
        lambda_c=0.9,
        rho=100,
        delta=0.001,
        p0=10,
        w0=0.5,
        sigma0=2,
    )
    expected = DampingEstimator(p).run(v, tau).damping
    np.testing.assert_allclose(
        [float(r[header.index("damping")]) for r in rows], expected, rtol=1e-9
    )


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("t,velocity,torque\n0,1,2\n0.001,abc,2\n", "line 3, column 'velocity': not a number"),
        ("t,velocity\n0,1\n", "lacks column(s) torque"),
        ("t,velocity,torque\n0,1,2\n\n0.001,1\n", "line 4: 2 columns"),
        ("t,velocity,torque\n0,1,inf\n", "line 2, column 'torque': infinite"),
        ("", "empty"),
        ("t,velocity,torque\n", "no data rows"),
        ("t,velocity,torque,damping\n0,1,2,3\n", "'damping' would be overwritten"),
        ("t,t,velocity,torque\n0,0,1,2\n", "appears twice"),
    ],
)
def test_malformed_files_get_a_clear_error_and_no_output(tmp_path, capsys, content, message):
    src = tmp_path / "bad.csv"
    src.write_text(content)
    out = tmp_path / "out.csv"
    assert main(["estimate", str(src), "-o", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()
    assert list(tmp_path.iterdir()) == [src]  # no temporary file left behind


def test_binary_file_and_bad_flag_from_a_real_process(tmp_path):
    src = tmp_path / "bin.csv"
    src.write_bytes(b"t,velocity,torque\n\xff\xfe\x00\x01")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vdamp_dash.cli",
            "estimate",
            str(src),
            "-o",
            str(tmp_path / "o.csv"),
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "UTF-8" in r.stderr and "Traceback" not in r.stderr
    write_log(tmp_path / "in.csv")
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "vdamp_dash.cli",
            "estimate",
            str(tmp_path / "in.csv"),
            "-o",
            str(tmp_path / "o.csv"),
            "--delta",
            "0.5",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "--delta" in r.stderr


def test_existing_output_survives_a_failed_run(tmp_path):
    out = tmp_path / "out.csv"
    out.write_text("precious\n")
    src = tmp_path / "bad.csv"
    src.write_text("t,velocity,torque\n0,1,2\n0.001,x,2\n")
    assert main(["estimate", str(src), "-o", str(out), "--no-progress"]) == 2
    assert out.read_text() == "precious\n"


# --------------------------------------------------------------------------------------------
# The output file: symlinks, devices, modes, a missing folder
# --------------------------------------------------------------------------------------------


def estimate(src, out, *extra):
    return main(["estimate", str(src), "-o", str(out), "--no-progress", *extra])


def test_output_through_a_symlink_writes_its_target_and_keeps_the_link(tmp_path):
    write_log(tmp_path / "in.csv", T=200)
    target = tmp_path / "real.csv"
    target.write_text("old\n")
    target.chmod(0o640)
    link = tmp_path / "link.csv"
    link.symlink_to(target.name)
    assert estimate(tmp_path / "in.csv", link) == 0
    assert link.is_symlink() and os.readlink(link) == "real.csv"
    header, rows = read_out(target)
    assert header[:3] == ["t", "velocity", "torque"] and len(rows) == 200
    assert stat.S_IMODE(target.stat().st_mode) == 0o640  # the replaced file's mode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.csv", "link.csv", "real.csv"]


def test_new_output_gets_the_mode_of_the_umask_not_0600(tmp_path):
    write_log(tmp_path / "in.csv", T=100)
    old = os.umask(0o022)
    try:
        assert estimate(tmp_path / "in.csv", tmp_path / "a.csv") == 0
        os.umask(0o002)
        assert estimate(tmp_path / "in.csv", tmp_path / "b.csv") == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.csv").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.csv").stat().st_mode) == 0o664


def test_output_to_a_fifo_is_written_into_not_replaced(tmp_path):
    write_log(tmp_path / "in.csv", T=300)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
    reader.start()
    assert estimate(tmp_path / "in.csv", fifo) == 0
    reader.join(10)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)  # still a FIFO
    lines = got[0].decode().splitlines()
    assert lines[0].startswith("t,velocity,torque,damping_ref,note,damping") and len(lines) == 301
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.csv", "pipe"]


def test_a_missing_output_folder_is_named_as_given(tmp_path, capsys):
    write_log(tmp_path / "in.csv", T=10)
    out = tmp_path / "nodir" / "out.csv"
    assert estimate(tmp_path / "in.csv", out) == 2
    err = capsys.readouterr().err
    assert f"{out}: No such file or directory" in err and ".part" not in err
    assert estimate(tmp_path / "in.csv", tmp_path) == 2
    assert f"{tmp_path}: is a folder" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# What CSV files are read, and what their errors say
# --------------------------------------------------------------------------------------------


def test_a_csv_with_a_byte_order_mark_is_read(tmp_path):
    v, tau = write_log(tmp_path / "plain.csv", T=500, extra=False)
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + (tmp_path / "plain.csv").read_bytes())
    assert estimate(bom, tmp_path / "out.csv") == 0
    header, rows = read_out(tmp_path / "out.csv")
    assert header[0] == "t" and len(rows) == 500
    expected = DampingEstimator(EstimatorParams()).run(v, tau).damping
    np.testing.assert_allclose([float(r[3]) for r in rows], expected, rtol=1e-9)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"t;velocity;torque\n0;1;2\n", "is the file separated by ';' rather than ','?"),
        (b"t\tvelocity\ttorque\n0\t1\t2\n", "is the file separated by '\\t' rather than ','?"),
        (
            b"t,velocity,torque\n" + b"0,1,2\n" * 10 + b'0,"1,2\n' + b"0,1,2\n" * 30,
            "line 12: 2 columns, the header has 3 (the row runs to line 42: a quote left open?)",
        ),
        (b"t,velocity,torque,note\n0,1,2,caf\xe9\n", "line 2, byte 10: not UTF-8 text"),
        (
            b"t,velocity,torque,note\n" + b"0,1,2,x\n" * 5000 + b"0,1,2,\xe9\n",
            "line 5002, byte 7: not UTF-8 text",
        ),
        ("t,velocity,torque\n0,1,2\n".encode("utf-16"), "line 1: UTF-16 text"),
    ],
    ids=["semicolons", "tabs", "open-quote", "latin1-line2", "latin1-line5002", "utf16"],
)
def test_csv_errors_name_the_cause_and_the_line(tmp_path, capsys, content, message):
    src = tmp_path / "bad.csv"
    src.write_bytes(content)
    assert estimate(src, tmp_path / "out.csv") == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == [src]


# --------------------------------------------------------------------------------------------
# vdamp estimate REC.mcap: what the re-estimate started from
# --------------------------------------------------------------------------------------------


def _recording(path, state):
    s = session_messages(duration=1.5, record_from=0.5)
    if state is not _KEEP:
        s.snapshot = state
    write_session(path, s)
    return s


_KEEP = object()


@pytest.mark.parametrize(
    ("state", "said"),
    [
        (_KEEP, "re-estimated with the recorded parameters and state\n"),
        (
            None,
            "re-estimated with the recorded parameters only, from a fresh state "
            "(no estimator state was recorded)",
        ),
        (
            {"seq": "x", "params": {"order": 99}},
            "re-estimated with the default parameters only, from a fresh state (the recorded "
            "estimator state was ignored: its params are invalid (order: at most 8",
        ),
        (
            {"seq": 499, "params": EstimatorParams().to_dict(), "weights": [[1.0]]},
            "re-estimated with the recorded parameters only, from a fresh state (the recorded "
            "estimator state was ignored: its weights, covariance or sigma do not fit",
        ),
    ],
    ids=["state", "no-state", "garbage-state", "unfit-state"],
)
def test_estimate_of_a_recording_says_what_it_started_from(tmp_path, capsys, state, said):
    path = tmp_path / "rec.mcap"
    _recording(path, state)
    assert estimate(path, tmp_path / "out.csv") == 0
    err = capsys.readouterr().err
    assert said in err, err
    if isinstance(state, dict) and state.get("seq") == "x":
        assert "its seq 'x' is not a sample number; it has no weights" in err


def test_estimate_of_a_recording_writes_the_re_estimates_exactly(tmp_path):
    from vdamp_dash import mcap_io, wire
    from vdamp_dash.mcap_estimate import reestimate

    def rec_messages(p, topic):
        with mcap_io.open_recording(p) as rec:
            return [m for m in rec.messages([topic])]

    path = tmp_path / "rec.mcap"
    _recording(path, _KEEP)
    assert estimate(path, tmp_path / "out.csv") == 0
    header, rows = read_out(tmp_path / "out.csv")
    with mcap_io.open_recording(path) as rec:
        ((device, out),) = reestimate(rec)[0].items()
    cols = [header.index(c) for c in ("velocity", "torque", "damping", "forgetting", "error")]
    got = np.array([[float(r[c]) for c in cols] for r in rows])
    assert got.shape[0] == out.seq.size > 100
    np.testing.assert_array_equal(got[:, 2], out.damping[:, 0])
    np.testing.assert_array_equal(got[:, 3], out.forgetting[:, 0])
    np.testing.assert_array_equal(got[:, 4], out.error[:, 0])
    # the samples' own numbers too, as recorded
    samples = [wire.read_sample(m.data) for m in rec_messages(path, "vdamp/rig1/sample")]
    np.testing.assert_array_equal(got[:, 0], [s.velocity[0] for s in samples])
    np.testing.assert_array_equal(got[:, 1], [s.torque[0] for s in samples])


def test_estimate_of_a_recording_keeps_a_symlink_writes_a_fifo_and_gives_the_usual_mode(
    tmp_path, capsys
):
    path = tmp_path / "rec.mcap"
    _recording(path, _KEEP)
    target = tmp_path / "real.csv"
    link = tmp_path / "link.csv"
    link.symlink_to(target.name)
    old = os.umask(0o022)
    try:
        assert estimate(path, link) == 0
    finally:
        os.umask(old)
    assert link.is_symlink() and os.readlink(link) == "real.csv"
    assert stat.S_IMODE(target.stat().st_mode) == 0o644
    assert read_out(target)[0][:3] == ["t", "seq", "stamp_ns"]
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(fifo.read_bytes()), daemon=True)
    reader.start()
    assert estimate(path, fifo) == 0
    reader.join(10)
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)  # written into, still a FIFO
    assert got and got[0].decode().splitlines() == target.read_text().splitlines()
    capsys.readouterr()
    out = tmp_path / "nodir" / "out.csv"
    assert estimate(path, out) == 2
    assert f"{out}: No such file or directory" in capsys.readouterr().err


def test_estimate_of_a_recording_says_why_samples_were_rejected(tmp_path, capsys):
    s = session_messages(duration=1.5, record_from=0.5)
    broken = 0
    for i, (topic, data, log_time) in enumerate(s.messages):
        if topic.endswith("/sample") and broken < 5 and i > 100:
            s.messages[i] = (topic, data.replace(b'"position"', b'"pos"'), log_time)
            broken += 1
    path = tmp_path / "rec.mcap"
    write_session(path, s)
    assert estimate(path, tmp_path / "out.csv") == 0
    err = capsys.readouterr().err
    assert "(5 samples rejected: position: required field of a sample is missing" in err, err


def test_a_recording_named_csv_is_named_for_what_it_is(tmp_path, capsys):
    path = tmp_path / "rec.mcap"
    _recording(path, _KEEP)
    wrong = tmp_path / "rec.csv"
    wrong.write_bytes(path.read_bytes())
    assert estimate(wrong, tmp_path / "out.csv") == 2
    assert "an MCAP recording, not CSV: name it .mcap" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--joint", "1"], "--joint: for MCAP input only"),
        (["--device", "rig1"], "--device: for MCAP input only"),
        (["--device", "rig1", "--joint", "0"], "--device, --joint: for MCAP input only"),
    ],
)
def test_mcap_only_flags_with_a_csv_log_are_refused_not_ignored(tmp_path, capsys, flags, named):
    write_log(tmp_path / "in.csv", T=10)
    out = tmp_path / "out.csv"
    assert main(["estimate", str(tmp_path / "in.csv"), "-o", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"vdamp: error: {named}; {tmp_path / 'in.csv'} is read as a CSV"), err
    assert not out.exists()
