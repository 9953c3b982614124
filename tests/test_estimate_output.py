"""The summary ``vdamp estimate`` prints (``vdamp_dash.estimate_output``): per joint, the median
damping and its spread, the torque NRMSE of eq. 30 and the samples held and rejected, counted
on logs where the test knows how many are."""

from __future__ import annotations

import csv
import re

import numpy as np
import pytest

from estimator import EstimatorParams, nrmse
from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash.cli import main

V_HOLD = EstimatorParams().v_hold
ROW = re.compile(
    r"^\s*(\d+)\s+(-?[\d.]+) \((-?[\d.]+) to (-?[\d.]+)\)\s+([\d.]+) %\s+([\d,]+)\s+([\d,]+)$"
)


def _table(err: str) -> dict[int, tuple[float, float, float, float, int, int]]:
    """joint -> (median, p25, p75, nrmse, held, rejected) from the printed table."""
    lines = err.splitlines()
    head = next(i for i, x in enumerate(lines) if x.split()[:1] == ["joint"])
    assert "median" in lines[head] and "held" in lines[head] and "rejected" in lines[head]
    rows = {}
    for line in lines[head + 1 :]:
        m = ROW.match(line)
        if not m:
            break
        j, med, lo, hi, pct, held, rej = m.groups()
        rows[int(j)] = (
            float(med), float(lo), float(hi), float(pct),
            int(held.replace(",", "")), int(rej.replace(",", "")),
        )  # fmt: skip
    return rows


def _read(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _column(header, rows, name):
    k = header.index(name)
    return np.array([float(r[k]) for r in rows])


@pytest.fixture
def crafted(tmp_path):
    """3,000 samples of tau = 3 v: a slow sine through zero (held where |v| < v_hold), with
    7 empty-valued (NaN) velocities, 5 velocities beyond v_max and 4 torques beyond tau_max."""
    T = 3000
    t = np.arange(T) / 1000.0
    v = 1.2 * np.sin(2 * np.pi * 0.5 * t)
    tau = 3.0 * v
    v[[100, 400, 900, 1300, 1700, 2100, 2600]] = np.nan
    v[[250, 800, 1250, 1900, 2400]] = 2000.0  # > v_max = 1000 rad/s
    tau[[300, 1100, 1600, 2200]] = 2e4  # > tau_max = 1e4 N m
    path = tmp_path / "log.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "velocity", "torque"])
        w.writerows(
            [f"{a:.3f}", repr(float(b)), repr(float(c))] for a, b, c in zip(t, v, tau, strict=True)
        )
    rejected = 7 + 5 + 4
    held = int(((np.abs(v) < V_HOLD) & (tau <= 1e4)).sum())  # (NaN compares False)
    assert 100 < held < T // 2
    return path, held, rejected


def test_csv_summary_counts_held_and_rejected_samples(crafted, tmp_path, capsys):
    path, held, rejected = crafted
    out = tmp_path / "out.csv"
    assert main(["estimate", str(path), "-o", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "wrote " in err and "3000 rows" in err
    table = _table(err)
    assert list(table) == [0], err
    med, lo, hi, pct, got_held, got_rejected = table[0]
    assert (got_held, got_rejected) == (held, rejected), err
    # the estimator's own output agrees: those are exactly the samples that did not update w
    header, rows = _read(out)
    assert int((_column(header, rows, "updated") == 0).sum()) == held + rejected
    # the damping column's median and quartiles; tau = 3 v, so about 3 N m s/rad
    damping = _column(header, rows, "damping")
    assert med == pytest.approx(np.median(damping), abs=5e-4), err
    assert (lo, hi) == pytest.approx(tuple(np.percentile(damping, [25, 75])), abs=5e-4), err
    assert lo <= med <= hi and med == pytest.approx(3.0, abs=0.05), err
    # the NRMSE (eq. 30) of the samples not rejected, of the file's own columns
    v, tau = _column(header, rows, "velocity"), _column(header, rows, "torque")
    kept = np.isfinite(v) & (np.abs(v) <= 1000) & (np.abs(tau) <= 1e4)
    want = nrmse(tau[kept], _column(header, rows, "torque_est")[kept])
    assert pct == pytest.approx(want, abs=0.005), err
    assert "v_hold = 0.15 rad/s" in err and "tau_max = 10000 N·m" in err


def test_csv_summary_follows_the_flags(crafted, tmp_path, capsys):
    """A wider dead zone holds more samples; the legend names the value used."""
    path, held, rejected = crafted
    out = tmp_path / "out.csv"
    assert main(["estimate", str(path), "-o", str(out), "--no-progress", "--v-hold", "0.5"]) == 0
    err = capsys.readouterr().err
    header, rows = _read(out)
    v, tau = _column(header, rows, "velocity"), _column(header, rows, "torque")
    slow = int(((np.abs(v) < 0.5) & (tau <= 1e4)).sum())
    assert slow > held
    assert _table(err)[0][4:] == (slow, rejected), err
    assert "v_hold = 0.5 rad/s" in err


def test_mcap_summary_has_a_row_per_joint(tmp_path, capsys):
    path = tmp_path / "rec.mcap"
    write_session(path, session_messages(duration=1.5, joints=3, record_from=0.5))
    out = tmp_path / "out.csv"
    assert main(["estimate", str(path), "-o", str(out), "--no-progress"]) == 0
    err = capsys.readouterr().err
    table = _table(err)
    assert sorted(table) == [0, 1, 2], err
    header, rows = _read(out)
    for j, (med, lo, hi, pct, held, rejected) in table.items():
        v = _column(header, rows, f"velocity_{j}")
        damping = _column(header, rows, f"damping_{j}")
        assert held == int((np.abs(v) < V_HOLD).sum()) > 0
        assert rejected == 0  # (the recorded samples are all plausible)
        assert held == int((_column(header, rows, f"updated_{j}") == 0).sum())
        assert med == pytest.approx(np.median(damping), abs=5e-4)
        assert (lo, hi) == pytest.approx(tuple(np.percentile(damping, [25, 75])), abs=5e-4)
        tau, est = _column(header, rows, f"torque_{j}"), _column(header, rows, f"torque_est_{j}")
        assert pct == pytest.approx(nrmse(tau, est), abs=0.005)
    # one joint: one row, of that joint
    assert main(["estimate", str(path), "-o", str(out), "--no-progress", "--joint", "2"]) == 0
    assert list(_table(capsys.readouterr().err)) == [2]
