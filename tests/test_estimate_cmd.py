"""`vdamp estimate` on good and malformed CSV files."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

from estimator import DampingEstimator, EstimatorParams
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
        "w1",
        "w2",
        "damping_std",
        "error",
        "updated",
    ]
    assert len(rows) == len(v) and rows[10][4] == "ok"
    expected = DampingEstimator(EstimatorParams()).run(v, tau)
    got = np.array([float(r[5]) for r in rows])
    np.testing.assert_allclose(got, expected.damping, rtol=1e-9)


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
