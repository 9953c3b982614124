"""The dashboard's one memory budget for its device buffers (dashboard.model.BufferBudget,
limits.DASH_BUFFER_BYTES): fake devices with many joints cannot take more, a real device still
gets in once they are silent, and the live and replay views share it."""

from __future__ import annotations

import gc

from vdamp_dash.dashboard.model import MAX_DEVICES, RATE_WINDOW_S, BufferBudget, DashboardModel
from vdamp_dash.limits import DASH_BUFFER_BYTES

JOINTS = 8


def _sample(stamp_ns: int, joints: int = JOINTS) -> bytes:
    z = ",".join(["0"] * joints)
    o = ",".join(["1"] * joints)
    return b'{"v":1,"seq":0,"stamp_ns":%d,"position":[%s],"velocity":[%s],"torque":[%s]}' % (
        stamp_ns, z.encode(), o.encode(), o.encode(),
    )  # fmt: skip


def test_fake_devices_with_many_joints_stay_within_the_budget():
    model = DashboardModel()
    t0 = 1000.0
    model.ingest([(f"vdamp/fake{i}/sample", _sample(i + 1)) for i in range(MAX_DEVICES)], now=t0)
    one = next(iter(model.devices.values())).nbytes
    kept = len(model.devices)
    assert kept == DASH_BUFFER_BYTES // one < MAX_DEVICES  # the budget binds, not the count
    assert model.budget.used() <= DASH_BUFFER_BYTES
    assert "limits.DASH_BUFFER_BYTES" in (model.last_error or "")
    # a real device while they are fresh: not kept; once one has been silent: kept
    model.ingest([("vdamp/rig1/sample", _sample(5))], now=t0 + 0.5)
    assert "rig1" not in model.devices
    model.ingest([("vdamp/rig1/sample", _sample(6))], now=t0 + RATE_WINDOW_S + 0.1)
    assert "rig1" in model.devices and len(model.devices) == kept
    assert model.budget.used() <= DASH_BUFFER_BYTES


def test_the_live_and_replay_views_share_one_budget():
    budget = BufferBudget(limit_bytes=0)
    live = DashboardModel(budget=budget)
    probe = DashboardModel(budget=BufferBudget())
    probe.ingest([("vdamp/p/sample", _sample(1, 1))], now=1.0)
    size = probe.devices["p"].nbytes
    budget.limit_bytes = 3 * size  # room for three one-joint devices in all
    live.ingest([(f"vdamp/l{i}/sample", _sample(1, 1)) for i in range(2)], now=1.0)
    replay = DashboardModel(budget=budget)
    replay.ingest([(f"vdamp/r{i}/sample", _sample(1, 1)) for i in range(2)], now=1.0)
    assert len(live.devices) == 2 and len(replay.devices) == 1
    assert budget.used() == 3 * size
    del replay  # a recording loaded anew: the old replay view gives its bytes back
    gc.collect()
    assert budget.used() == 2 * size
