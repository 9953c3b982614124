"""The Dashboard in-process on real Zenoh sessions (no browser): devices, banners, what it sends.

A small publisher made of wire encoders plays two devices; the dashboard's controls are set
from the program (as a tab would) and what reaches the wire is checked by a subscriber.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import pytest
import zenoh
from viser import UploadedFile

from estimator import EstimatorParams
from tests.conftest import wait_until
from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import replay, wire
from vdamp_dash.dashboard.app import TOUCH_HOLD_S, Dashboard, check_port_free
from vdamp_dash.errors import CliError
from vdamp_dash.live.zenoh_conf import free_tcp_port
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config


class Publisher:
    """Samples of ``arm`` (2 joints, no estimator) and ``rig`` (1 joint, with estimates)."""

    def __init__(self, session: zenoh.Session, rate: float = 200.0) -> None:
        self.session, self.period = session, 1.0 / rate
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)

    def run(self) -> None:
        k, t0 = 0, time.time_ns()
        while not self.stop.is_set():
            stamp = t0 + int(k * self.period * 1e9)
            v = math.sin(k / 50)
            for device, joints in (("arm", 2), ("rig", 1)):
                s = wire.Sample(
                    seq=k,
                    stamp_ns=stamp,
                    position=[0.1 * v] * joints,
                    velocity=[v] * joints,
                    torque=[3 * v] * joints,
                    normal_force=[50.0] * joints,
                    damping_ref=[3.0] * joints,
                )
                self.session.put(wire.sample_key(device), s.to_json())
            e = wire.Estimate(
                seq=k,
                stamp_ns=stamp,
                damping=[3.0],
                torque_est=[3 * v],
                forgetting=[0.95],
                weights=[[3.0, 0.0]],
                damping_std=[0.05],
                updated=[True],
                config_rev=0,
            )
            self.session.put(wire.estimate_key("rig"), e.to_json())
            k += 1
            time.sleep(self.period)


@pytest.fixture
def setup() -> Iterator[tuple[Dashboard, dict[str, list[bytes]], Publisher]]:
    endpoint = free_tcp_endpoint()
    with (
        zenoh.open(test_config(listen=endpoint)) as dash_session,
        zenoh.open(test_config(connect=endpoint)) as other,
    ):
        got: dict[str, list[bytes]] = {}

        def on_put(s: zenoh.Sample) -> None:
            got.setdefault(str(s.key_expr), []).append(s.payload.to_bytes())

        subs = [
            other.declare_subscriber(k, on_put)
            for k in ("vdamp/*/reference", "vdamp/*/estimator/config", "vdamp/*/sim/excitation")
        ]
        dash = Dashboard(dash_session, port=0, recordings=None).start()
        pub = Publisher(other)
        try:
            yield dash, got, pub
        finally:
            pub.stop.set()
            if pub.thread.is_alive():
                pub.thread.join(2)
            dash.close()
            for s in subs:
                s.undeclare()


def banner(dash: Dashboard) -> str:
    return dash.gui.banner.content if dash.gui.banner.visible else ""


def test_banners_devices_and_joints(setup):
    dash, _, pub = setup
    wait_until(lambda: "No device is publishing" in banner(dash), 10, what="the no-device banner")
    pub.thread.start()
    wait_until(lambda: set(dash.gui.device.options) == {"arm", "rig"}, 20, what="two devices")
    assert dash.gui.device.visible  # several devices: the selector is shown
    dash.gui.device.value = "arm"
    wait_until(lambda: dash.gui.joint.options == ("0", "1"), 10, what="arm's two joints")
    wait_until(lambda: dash.panel_label == "vdamp · arm · live damping", 5, what="arm's title")
    # "selected joint only" is shown by the slow refresh, up to a period after the joint list
    wait_until(
        lambda: dash.gui.joint.visible and dash.gui.only_joint.visible, 5, what="joint selectors"
    )
    wait_until(lambda: "No estimator answers for arm" in banner(dash), 10, what="no estimator")
    dash.gui.device.value = "rig"
    wait_until(lambda: not dash.gui.joint.visible, 10, what="one joint: no joint selector")
    wait_until(lambda: banner(dash) == "", 10, what="no banner for a device with estimates")
    assert dash.panel_label == "vdamp · rig · live damping"
    wait_until(lambda: "NRMSE" in dash.gui.readouts.content, 10, what="readouts")
    pub.stop.set()
    wait_until(lambda: "No sample from rig" in banner(dash), 10, what="the stale-device banner")


def test_controls_send_validated_messages(setup):
    dash, got, pub = setup
    pub.thread.start()
    wait_until(lambda: dash.selection().device is not None, 20, what="a device selected")
    device = dash.selection().device
    g = dash.gui
    # a valid reference is sent, encoded by the wire module
    g.profile.value = "sine"
    g.profile_params["sine"]["mean"].value = 4.0
    assert dash.send_reference()
    key = wire.reference_key(device)
    wait_until(lambda: key in got, 10, what="the reference on the wire")
    ref = wire.decode_reference(got[key][-1])
    assert ref.profile == "sine" and ref.params["mean"] == 4.0
    # an invalid one is not: sine 4 +- 5 would go below zero
    n = len(got[key])
    g.profile_params["sine"]["amplitude"].value = 5.0
    assert not dash.send_reference()
    g.profile.value = "steps"
    g.steps_values.value = "2, x, 4"
    assert not dash.send_reference()
    g.steps_values.value = "2, 3.5, 4"
    assert dash.send_reference()
    wait_until(lambda: len(got[key]) == n + 1, 10, what="only the valid steps reference")
    assert wire.decode_reference(got[key][-1]).params["values"] == (2.0, 3.5, 4.0)
    # estimator parameters, one at a time; the log sliders send 10 ** value
    g.estimator_log["rho"].value = 2.0
    assert dash.send_config(None, "rho")
    g.estimator["order"].value = 3
    assert dash.send_config(None, "order")
    ckey = wire.config_key(device)
    wait_until(lambda: len(got.get(ckey, [])) >= 2, 30, what="two configs")
    params = {}
    for payload in got[ckey]:
        params.update(wire.decode_config(payload).params)
    assert params == {"rho": 100.0, "order": 3}
    # the simulator's excitation: a partial Excitation dict
    g.hold.value = True
    assert dash.send_excitation()
    xkey = f"vdamp/{device}/sim/excitation"
    wait_until(lambda: xkey in got, 10, what="the excitation")
    assert json.loads(got[xkey][-1])["kind"] == "hold"


def test_a_stale_status_never_undoes_a_users_change(setup):
    """The device's reported reference is shown on the controls, but a report that has not
    caught up with a user's change yet must not undo it, not even in the instant between viser
    setting the control's value and the control's callback sending it."""
    dash, got, pub = setup
    pub.thread.start()
    wait_until(lambda: dash.selection().device is not None, 20, what="a device selected")
    device = dash.selection().device
    g = dash.gui
    reported = {"profile": "constant", "value": 4.5}
    status = wire.Status(
        "sim", device, time.time_ns(), 1, 1000.0, {}, 1.0, extra={"reference": reported}
    )
    pub.session.put(wire.status_key(device), status.to_json())
    wait_until(
        lambda: (
            g.profile.value == "constant" and g.profile_params["constant"]["value"].value == 4.5
        ),
        20,
        what="the reported reference on the controls",
    )
    # a tab picks sine: viser stores the value, then runs the callback; a refresh in between
    # still has the report of constant 4.5
    g.profile._impl.value = "sine"
    dash._sync_controls(dash.model.status_of(device), time.monotonic())
    assert g.profile.value == "sine"
    assert dash.send_reference()  # what the callback does
    key = wire.reference_key(device)
    wait_until(lambda: key in got, 10, what="the reference on the wire")
    assert wire.decode_reference(got[key][-1]).profile == "sine"
    # within the hold the old report is not shown; after it, a device that did not take the
    # change is shown as it is
    dash._sync_controls(dash.model.status_of(device), time.monotonic())
    assert g.profile.value == "sine"
    dash._sync_controls(dash.model.status_of(device), time.monotonic() + TOUCH_HOLD_S + 0.1)
    assert g.profile.value == "constant"


class Tab:
    """The browser tab a control's event comes from (what the callbacks use of it)."""

    def __init__(self) -> None:
        self.notes: list[str] = []
        self.bodies: list[str] = []

    def add_notification(self, title: str, body: str, **kw) -> None:
        self.notes.append(title)
        self.bodies.append(body)


def from_tab(handle, tab: Tab | None = None) -> SimpleNamespace:
    return SimpleNamespace(client=tab or Tab(), client_id=1, target=handle)


def keystroke(handle, x: float | bool, tab: Tab | None = None) -> None:
    """A tab's report of a control (a number box, a checkbox): viser stores the value, then
    calls the control's callbacks (a number box reports at every keystroke)."""
    handle._impl.value = x
    for callback in handle._impl.update_cb:
        callback(from_tab(handle, tab))


def report(pub: Publisher, device: str, **extra) -> None:
    """The simulator's status, as it reports its reference and excitation."""
    status = wire.Status("sim", device, time.time_ns(), 1, 1000.0, {}, 1.0, extra=extra)
    pub.session.put(wire.status_key(device), status.to_json())


def test_a_refused_change_goes_back_to_what_the_device_reported(setup):
    dash, _, pub = setup
    pub.thread.start()
    wait_until(lambda: dash.selection().device is not None, 20, what="a device selected")
    device, g = dash.selection().device, dash.gui
    sine = g.profile_params["sine"]
    g.profile.value = "sine"
    sine["mean"].value, sine["amplitude"].value = 3.0, 1.0
    assert dash.send_reference(from_tab(sine["mean"]))  # sent: sine 3 +- 1
    # then the device reports sine 6 +- 5 (set from another tab, or the command line)
    report(pub, device, reference={"profile": "sine", "mean": 6.0, "amplitude": 5.0})
    wait_until(lambda: "sim" in dash.model.status_of(device), 10, what="the status")
    dash._sync_controls(dash.model.status_of(device), time.monotonic() + TOUCH_HOLD_S + 0.1)
    assert (sine["mean"].value, sine["amplitude"].value) == (6.0, 5.0)
    # a tab moves the mean to 4: 4 +- 5 goes below zero, refused, and back to 6 (not to 3)
    sine["mean"]._impl.value = 4.0  # viser stores it, then runs the callback
    tab = Tab()
    assert not dash.send_reference(from_tab(sine["mean"], tab))
    assert tab.notes == ["Reference not sent"]
    assert (sine["mean"].value, sine["amplitude"].value) == (6.0, 5.0)


def test_the_reference_controls_show_the_selected_joints_reference(setup):
    """With joints that follow different references, the simulator reports ``reference: null``
    and one profile per joint in ``references``: the controls show the selected joint's."""
    dash, _, pub = setup
    pub.thread.start()
    wait_until(lambda: "arm" in dash.gui.device.options, 20, what="the two-joint device")
    g = dash.gui
    g.device.value = "arm"
    wait_until(lambda: g.joint.options == ("0", "1"), 10, what="arm's two joints")
    sine = {"profile": "sine", "mean": 6.0, "amplitude": 2.5, "frequency": 0.2}
    report(pub, "arm", reference=None, references=[{"profile": "constant", "value": 5.5}, sine])
    constant = g.profile_params["constant"]["value"]
    wait_until(
        lambda: g.profile.value == "constant" and constant.value == 5.5,
        10,
        what="joint 0's reference on the controls",
    )
    g.joint.value = "1"
    shown = g.profile_params["sine"]
    wait_until(
        lambda: (
            g.profile.value == "sine"
            and (shown["mean"].value, shown["amplitude"].value, shown["frequency"].value)
            == (6.0, 2.5, 0.2)
        ),
        10,
        what="joint 1's reference on the controls",
    )
    g.joint.value = "0"
    wait_until(lambda: g.profile.value == "constant", 10, what="joint 0's reference again")
    assert constant.value == 5.5
    # a status without references (another simulator): the common reference is shown
    report(pub, "arm", reference={"profile": "constant", "value": 1.5})
    wait_until(lambda: constant.value == 1.5, 10, what="the common reference")


def test_a_report_does_not_undo_a_change_in_flight(setup):
    """Also a report that is news (after the hold) leaves a control alone whose new value a
    tab has set and whose callback has not sent yet."""
    dash, _, pub = setup
    pub.thread.start()
    wait_until(lambda: dash.selection().device is not None, 20, what="a device selected")
    device, g = dash.selection().device, dash.gui
    value = g.profile_params["constant"]["value"]
    g.profile.value = "constant"
    value.value = 4.0
    assert dash.send_reference(from_tab(value))
    report(pub, device, reference={"profile": "constant", "value": 4.0})
    wait_until(lambda: "sim" in dash.model.status_of(device), 10, what="the status")
    value._impl.value = 7.0  # a tab's move, its callback pending
    dash._sync_controls(dash.model.status_of(device), time.monotonic() + TOUCH_HOLD_S + 0.1)
    assert value.value == 7.0
    assert dash.send_reference(from_tab(value))  # what the callback then does
    assert dash.reference_from_controls().params["value"] == 7.0


def test_a_typed_value_beyond_a_slider_goes_to_its_end_as_a_slider_move(setup):
    dash, got, pub = setup
    pub.thread.start()
    wait_until(lambda: dash.selection().device is not None, 20, what="a device selected")
    device, g = dash.selection().device, dash.gui
    g.profile.value = "constant"
    value, rho = g.profile_params["constant"]["value"], g.estimator_log["rho"]

    tab = Tab()
    keystroke(value, 50.0, tab)  # the slider goes to 10
    keystroke(rho, 400.0, tab)  # log10: 10 ** 400 overflows a float; the slider goes to 6
    keystroke(g.window, 1000.0)
    # when the typed change is sent, once the box is still (coalesce.py)
    wait_until(
        lambda: (value.value, rho.value, g.window.value) == (10.0, 6.0, 60.0),
        10,
        what="the typed values brought into their sliders' ranges",
    )
    rkey, ckey = wire.reference_key(device), wire.config_key(device)
    wait_until(lambda: rkey in got and ckey in got, 10, what="the reference and the config")
    time.sleep(0.3)
    assert [wire.decode_reference(p).params["value"] for p in got[rkey]] == [10.0]
    assert [wire.decode_config(p).params["rho"] for p in got[ckey]] == [1e6]
    # and the tab that typed them is told what was sent instead
    wait_until(lambda: len(tab.bodies) == 2, 5, what="two notifications")
    assert sorted(tab.bodies) == [
        "D_d (N m s/rad): 50 is outside 0 to 10; 10 sent",
        "log10 ρ: 400 is outside -2 to 6; 6 sent",
    ]
    assert set(tab.notes) == {"Brought into the slider's range"}


def test_a_number_typed_key_by_key_is_sent_once_finished(setup):
    """viser reports a slider's number box at every keystroke: typing 50 into the 0-10 damping
    slider reports 5, then 50 (made 10); typing 0.95 into λ_c reports 0 (made its minimum),
    0.9, 0.95. Only the finished values go on the wire, once each."""
    dash, got, pub = setup
    pub.thread.start()
    wait_until(lambda: dash.selection().device is not None, 20, what="a device selected")
    device, g = dash.selection().device, dash.gui
    g.profile.value = "constant"
    value, lam = g.profile_params["constant"]["value"], g.estimator["lambda_c"]

    for x in (5.0, 50.0):
        keystroke(value, x)
    for x in (0.0, 0.9, 0.95):
        keystroke(lam, x)
        assert lam.value == x  # a partial value is left as typed (not made the slider's 0.5)
    rkey, ckey = wire.reference_key(device), wire.config_key(device)
    wait_until(lambda: rkey in got and ckey in got, 10, what="the reference and the config")
    dash.outbox.flush()
    time.sleep(1.5)  # longer than the coalescing's longest wait: anything else would be here
    assert [wire.decode_reference(p).params["value"] for p in got[rkey]] == [10.0]
    assert [wire.decode_config(p).params["lambda_c"] for p in got[ckey]] == [0.95]


def test_an_unfinished_number_beyond_the_slider_waits_for_more_keystrokes(setup, monkeypatch):
    """On a slow page keystrokes come more than the coalescing's 0.4 s apart: the 0 of 0.97
    typed into λ_c (0.5 to 1) was brought to 0.5, sent, and written back into the box under
    the cursor. A value beyond the range now waits (OUT_OF_RANGE_WAIT_S, made long here so
    that the test does not depend on the machine's speed)."""
    from vdamp_dash.dashboard import app as app_module

    monkeypatch.setattr(app_module, "OUT_OF_RANGE_WAIT_S", 60.0)
    dash, got, pub = setup
    pub.thread.start()
    wait_until(lambda: dash.selection().device is not None, 20, what="a device selected")
    device, lam = dash.selection().device, dash.gui.estimator["lambda_c"]

    keystroke(lam, 0.0)
    time.sleep(1.0)  # a slow page: more than the 0.4 s after which an in-range value is sent
    assert lam.value == 0.0 and wire.config_key(device) not in got
    keystroke(lam, 0.97)
    ckey = wire.config_key(device)
    wait_until(lambda: ckey in got, 10, what="the config")
    dash.outbox.flush()
    time.sleep(1.5)
    assert [wire.decode_config(p).params["lambda_c"] for p in got[ckey]] == [0.97]


def test_replay_seek_and_settings(tmp_path):
    """A seek from a tab is not undone by the refresh moving the slider with the replay, and a
    replay's recorded settings are not put on the controls of the live devices."""
    path = tmp_path / "a.mcap"
    params = EstimatorParams(order=4, variant="paper")
    write_session(path, session_messages(duration=8.0, record_from=0.5, params=params))
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=str(tmp_path))  # not started: refreshed here
        try:
            rec = dash.recording
            rec.refresh(force=True)
            assert rec.sessions.value == "a.mcap"
            assert rec.start_replay()
            rec.controller.speed = 1.0
            wait_until(lambda: rec.controller.position_s > 0.5, 10, what="the replay playing")
            rec.refresh()
            rec.seek._impl.value = 6.0  # a tab drags the slider to 6 s; a refresh comes first
            rec.refresh()
            assert rec.seek.value == 6.0
            for callback in rec.seek._impl.update_cb:
                callback(from_tab(rec.seek))
            wait_until(lambda: rec.controller.position_s >= 6.0, 10, what="the seek to 6 s")
            dash._refresh_slow(time.monotonic())
            live = EstimatorParams().order  # the live default, not the recorded 4
            assert dash.gui.estimator["order"].value == live
            assert dash.gui.variant.value == "robust"
        finally:
            dash.close()


def test_the_loop_checkbox_plays_the_recording_again(tmp_path):
    """Loop, ticked in a tab, makes the replay start again at its end (issue 5's --loop, on the
    page): the controller is told at once and at Play, and the position readout counts passes."""
    path = tmp_path / "a.mcap"
    write_session(path, session_messages(duration=2.0, record_from=0.2))
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=str(tmp_path))  # not started: refreshed here
        try:
            rec = dash.recording
            rec.refresh(force=True)
            keystroke(rec.loop, True)  # a tab ticks loop before any replay
            rec.speed.value = "max"
            assert rec.start_replay()
            assert rec.controller.loop
            wait_until(lambda: rec.controller.passes >= 3, 30, what="three passes")
            rec.refresh()
            assert " · pass " in rec.position.content and rec.controller.playing
            keystroke(rec.loop, False)  # unticked: the pass being played is the last
            wait_until(lambda: rec.controller.ended, 30, what="the end of the last pass")
            assert not rec.controller.playing
        finally:
            dash.close()


def test_a_replay_seeked_back_keeps_the_recordings_time_on_the_charts(tmp_path):
    """The charts' x during a replay is the recording's time, the position slider's: seeked
    back from 6 s to 2 s, the charts started again at 0 s (a jump back in time starts a new
    session, with a new origin), so the x axis said 1 s where the slider said 3 s; and the
    recording's seq gaps were counted again at every seek (the drops grew with each pass)."""
    path = tmp_path / "a.mcap"
    session = session_messages(duration=8.0, record_from=0.5)
    # a gap of 100 samples in the recording, at about 1.5 s
    session.messages[:] = [
        m for m in session.messages
        if not (m[0].endswith("/sample") and 1500 <= json.loads(m[1])["seq"] < 1600)
    ]  # fmt: skip
    write_session(path, session)
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as zs:
        dash = Dashboard(zs, port=0, recordings=str(tmp_path))  # not started: driven here
        try:
            rec = dash.recording
            rec.refresh(force=True)
            assert rec.start_replay()
            rec.controller.speed = 4.0
            wait_until(lambda: rec.controller.position_s > 6.0, 20, what="the replay at 6 s")
            model = dash.replay_model

            def device():
                with model.lock:
                    return model.devices.get("rig1")

            def x_end() -> float:
                with model.lock:
                    return device().t_end()

            # paused, the samples on their way reach the model (read while playing at 4x, the
            # model was once 1.1 s behind the position in a CI run: a fraction of a second of
            # ingest is seconds of recording)
            rec.controller.pause()
            wait_until(
                lambda: x_end() == pytest.approx(rec.controller.position_s, abs=0.5),
                10,
                what="the charts' x at the replay's position",
            )
            gaps = device().counts["gaps"]
            assert gaps == 100
            rec.controller.seek(2.0)
            rec.controller.speed = 1.0
            rec.controller.play()
            wait_until(
                lambda: device().counts["sessions"] >= 1 and x_end() > 2.5, 20,
                what="the replay again after 2 s",
            )  # fmt: skip
            assert x_end() == pytest.approx(rec.controller.position_s, abs=0.5)
            assert device().counts["gaps"] == 0  # the gap at 1.5 s is before the seek
        finally:
            dash.close()


def test_back_to_live_shows_the_live_device_joint_and_estimator_again(setup, tmp_path):
    """A replay with re-estimation: the Estimator controls steer the re-estimation. Back to
    live, they show the live estimator's parameters again, and the device and joint selected
    before the replay are selected again (not the first device in the list)."""
    dash, got, pub = setup
    write_session(tmp_path / "a.mcap", session_messages(duration=3.0, record_from=0.5))
    rec, g = dash.recording, dash.gui
    rec.folder = str(tmp_path)
    rec.refresh(force=True)
    pub.thread.start()
    wait_until(lambda: set(g.device.options) == {"arm", "rig"}, 20, what="two devices")
    live = EstimatorParams(order=4, variant="paper", lambda_min=0.97).to_dict()
    status = wire.Status("estimator", "rig", time.time_ns(), 1, 200.0, {}, 1.0, params=live)
    pub.session.put(wire.status_key("rig"), status.to_json())

    def back_to_live() -> None:
        for callback in rec.live._impl.update_cb:
            callback(from_tab(rec.live))

    g.device.value = "rig"  # not the first in the list
    wait_until(lambda: g.estimator["order"].value == 4, 10, what="the live estimator's order")
    rec.reestimate.value = True
    assert rec.start_replay()
    wait_until(lambda: dash.selection().device == "rig1", 10, what="the replay's device")
    wait_until(lambda: dash.panel_label == "vdamp · rig1 · replay", 5, what="the replay's title")
    order = g.estimator["order"]
    order._impl.value = 6  # a tab moves the order: it goes to the re-estimation
    assert dash.send_config(from_tab(order), "order")
    assert rec.controller.reestimate.order == 6
    back_to_live()
    assert dash.selection().device == "rig" and g.device.value == "rig"
    assert (order.value, g.variant.value, g.estimator["lambda_min"].value) == (4, "paper", 0.97)
    assert wire.config_key("rig") not in got  # the live estimator was never sent the 6
    # the joint too: arm's joint 1, through a replay of a one-joint device; arm has no
    # estimator, so the controls go back to what they showed before the replay
    g.device.value = "arm"
    wait_until(lambda: g.joint.options == ("0", "1"), 10, what="arm's two joints")
    g.joint.value = "1"
    assert rec.start_replay()
    wait_until(lambda: g.joint.options == ("0",), 10, what="the replay's one joint")
    order._impl.value = 7
    assert dash.send_config(from_tab(order), "order")
    back_to_live()
    assert (g.device.value, g.joint.value) == ("arm", "1")
    assert (dash.selection().device, dash.selection().joint) == ("arm", 1)
    assert order.value == 4
    assert wire.config_key("arm") not in got


def test_a_change_made_while_a_replay_is_shown_goes_nowhere(setup, tmp_path):
    """A replay without re-estimation: a reference, an excitation or an estimator parameter set
    on the page is not sent to the live device that has the replayed device's name (rig1),
    the tab is told why, and the control goes back to what it showed."""
    dash, got, pub = setup
    write_session(tmp_path / "a.mcap", session_messages(duration=3.0, record_from=0.5))
    rec, g = dash.recording, dash.gui
    rec.folder = str(tmp_path)
    rec.refresh(force=True)
    put = dash.outbox.put
    asked: list[str] = []  # every message the dashboard asks to publish
    dash.outbox.put = lambda key, *a: (asked.append(key), put(key, *a))[1]
    assert rec.start_replay()
    wait_until(lambda: dash.selection().device == "rig1", 10, what="the replay's device")
    wait_until(lambda: dash.panel_label == "vdamp · rig1 · replay", 5, what="the replay's title")
    order = g.estimator["order"]
    before = order.value
    tab = NotedTab()
    order._impl.value = before + 1
    assert not dash.send_config(from_tab(order, tab), "order")
    assert order.value == before
    g.amplitude._impl.value = 0.25
    assert not dash.send_excitation(from_tab(g.amplitude, tab))
    profile = g.profile.value
    other = next(p for p in g.profile.options if p != profile)
    g.profile._impl.value = other
    assert not dash.send_reference(from_tab(g.profile, tab))
    assert g.profile.value == profile  # put back: it was not sent (it stayed, and then kept
    # the live reference from showing after Back to live)
    # told once: a key held down on a slider repeats, and the refusals piled up
    assert [t for t, _, _ in tab.shown] == ["order not sent"]
    assert "shows a replay of rig1" in tab.shown[0][1] and "re-estimate" in tab.shown[0][1]
    assert asked == [] and not got


class NotedTab(Tab):
    """A tab that keeps its notifications' title, body and color."""

    def __init__(self) -> None:
        super().__init__()
        self.shown: list[tuple[str, str, str | None]] = []

    def add_notification(self, title: str, body: str, **kw) -> None:
        super().add_notification(title, body, **kw)
        self.shown.append((title, body, kw.get("color")))


def test_an_upload_cut_short_is_saved_with_a_warning_of_what_was_lost(tmp_path):
    """A tab uploads a whole recording (green), its first 60 % (orange, naming what was lost),
    and a file that is not MCAP (red, nothing saved); a German name is kept as it is."""
    source = tmp_path / "source.mcap"
    write_session(source, session_messages(duration=3.0, record_from=0.5))
    data = source.read_bytes()
    folder = tmp_path / "recordings"
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=str(folder))  # not started: driven here
        try:
            rec = dash.recording

            def upload(name: str, content: bytes) -> tuple[str, str, str | None]:
                tab = NotedTab()
                rec.upload._impl.value = UploadedFile(name, content)  # what a tab sends
                for callback in rec.upload._impl.update_cb:
                    callback(from_tab(rec.upload, tab))
                assert len(tab.shown) == 1
                return tab.shown[0]

            title, body, color = upload("Messung_Dämpfer_1.mcap", data)
            assert (title, color) == ("Recording uploaded", "green")
            assert "Messung_Dämpfer_1.mcap" in body
            assert rec.sessions.value == "Messung_Dämpfer_1.mcap"

            title, body, color = upload("Messung_Dämpfer_2.mcap", data[: len(data) * 6 // 10])
            assert (title, color) == ("Recording uploaded, damaged", "orange")
            assert "not closed properly" in body and "lost" in body
            assert rec.sessions.value == "Messung_Dämpfer_2.mcap"
            assert (folder / "Messung_Dämpfer_2.mcap").stat().st_size == len(data) * 6 // 10

            title, body, color = upload("notes.mcap", b"hello")
            assert (title, color) == ("Upload refused", "red") and "not an MCAP file" in body
            assert sorted(os.listdir(folder)) == [f"Messung_Dämpfer_{k}.mcap" for k in (1, 2)]

            folder_file = tmp_path / "not-a-folder"
            folder_file.write_text("")
            rec.folder = str(folder_file)  # the recordings folder cannot be written: said
            title, body, color = upload("more.mcap", data)
            assert (title, color) == ("Upload failed", "red") and str(folder_file) in body
        finally:
            dash.close()


def test_the_recording_in_progress_is_not_listed_as_damaged(setup, tmp_path):
    """While Record runs, the session browser lists the file being written; it said "file was
    not closed properly (no summary)" of it, as of a recorder that was killed. It says that it
    is being recorded, and once stopped the file is listed as a finished one."""
    dash, got, pub = setup
    pub.thread.start()
    rec = dash.recording
    rec.folder = str(tmp_path)
    wait_until(lambda: dash.live_model.device_names(), 20, what="a device")
    record = lambda: [cb(from_tab(rec.record)) for cb in rec.record._impl.update_cb]  # noqa: E731
    record()
    assert rec.recorder is not None and rec.recorder.recording
    time.sleep(1.5)  # a chunk or two on disk
    rec.refresh(force=True)
    name = os.path.basename(rec.recorder.stats.path)
    assert rec.sessions.value == name
    assert "not closed properly" not in rec.session_info.content
    assert "being recorded" in rec.session_info.content
    record()  # Stop recording
    assert rec.sessions.value == name
    assert "being recorded" not in rec.session_info.content
    assert "⚠" not in rec.session_info.content


def test_the_upload_limit_is_spelled_the_same_on_the_page_in_the_refusal_and_the_docs(tmp_path):
    limit = replay.binary_size(replay.MAX_UPLOAD_BYTES)
    assert limit == "256 MiB"
    docs = Path(__file__).resolve().parent.parent / "docs"
    assert f"at most {limit}" in (docs / "dashboard.md").read_text()
    assert f"`MAX_UPLOAD_BYTES`, {limit}" in (docs / "recording.md").read_text()
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=str(tmp_path))  # not started: driven here
        try:
            rec = dash.recording
            assert rec.upload.hint == f"at most {limit}"
            big = UploadedFile("big.mcap", bytes(replay.MAX_UPLOAD_BYTES + 1))
            rec.upload._impl.value = big  # what viser stores once a tab has sent it all
            tab = NotedTab()
            for callback in rec.upload._impl.update_cb:
                callback(from_tab(rec.upload, tab))
            del big
            [(title, body, color)] = tab.shown
            assert (title, color) == ("Upload refused", "red")
            assert body == (
                f"big.mcap: 256.0 MiB ({replay.MAX_UPLOAD_BYTES + 1:,} bytes), "
                f"more than the limit of {limit}"
            )
            assert rec.upload.value.content == b""  # the button holds no refused data
        finally:
            dash.close()


def test_an_upload_is_not_kept_by_the_button_once_handled(tmp_path):
    """viser keeps the last upload as the button's value: the dashboard takes it out."""
    source = tmp_path / "source.mcap"
    write_session(source, session_messages(duration=2.0, record_from=0.5))
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=str(tmp_path / "recordings"))
        try:
            rec = dash.recording
            for name, content in (("good.mcap", source.read_bytes()), ("bad.mcap", b"hello")):
                rec.upload._impl.value = UploadedFile(name, content)
                tab = NotedTab()
                for callback in rec.upload._impl.update_cb:
                    callback(from_tab(rec.upload, tab))
                assert len(tab.shown) == 1
                assert rec.upload.value.content == b""
            assert os.listdir(tmp_path / "recordings") == ["good.mcap"]
        finally:
            dash.close()


def test_an_upload_over_the_limit_is_refused_when_announced_and_its_parts_dropped(tmp_path):
    """The messages of viser's upload button, through the server's own dispatch: the size in
    the first message is over the limit (or 0), so no part is kept and on_upload never runs;
    an upload within the limit goes through as before."""
    from viser._messages import FileTransferPart, FileTransferStartUpload

    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=str(tmp_path))
        try:
            rec, server = dash.recording, dash.server
            rec.max_upload_bytes = 1000
            handled: list[str] = []
            rec.upload.on_upload(lambda event: handled.append(event.target.value.name))
            states = server.gui._current_file_upload_states
            button = rec.upload._impl.uuid

            def send(message) -> None:
                asyncio.run_coroutine_threadsafe(
                    server._websock_server._handle_incoming_message(7, message),
                    server.gui._event_loop,
                ).result(10)

            send(FileTransferStartUpload(button, "t1", "big.mcap", "", 4, 4000))
            for i in range(3):  # the tab sends its parts anyway: they are dropped as they come
                send(FileTransferPart(button, "t1", i, b"x" * 1000))
                assert states == {}
            send(FileTransferPart(button, "t1", 3, b"x" * 1000))
            send(FileTransferStartUpload(button, "t0", "empty.mcap", "", 0, 0))
            time.sleep(0.5)  # (on_upload would run in viser's thread pool)
            assert handled == []  # neither reached on_upload
            assert states == {}
            assert [name for name, _ in rec.upload_guard.refused] == ["big.mcap", "empty.mcap"]
            assert "more than the limit of 1000 B" in rec.upload_guard.refused[0][1]
            assert "the file is empty" in rec.upload_guard.refused[1][1]
            send(FileTransferStartUpload(button, "t2", "small.mcap", "", 2, 800))
            assert set(states) == {"t2"}  # within the limit: viser takes it
            send(FileTransferPart(button, "t2", 0, b"y" * 400))
            assert states["t2"]["transferred_bytes"] == 400
            send(FileTransferPart(button, "t2", 1, b"y" * 400))
            assert states == {} and rec.upload.value.name == "small.mcap"  # viser joined it
        finally:
            dash.close()


def test_a_taken_port_is_refused_before_anything_starts():
    port = free_tcp_port()
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
        s.listen()
        with pytest.raises(CliError, match=f"port {port} on 127.0.0.1 is already in use"):
            check_port_free("127.0.0.1", port)
    check_port_free("127.0.0.1", 0)  # any free port


@pytest.mark.parametrize(
    ("host", "error"),
    [
        ("192.0.2.1", "cannot listen on 192.0.2.1:0: Cannot assign requested address"),
        ("999.1.1.1", "--host 999.1.1.1: "),
    ],
)
def test_a_host_that_cannot_be_listened_on_is_refused_with_any_free_port(host, error):
    """(viser, given such a host, hung for ever in its start, deaf to SIGTERM.) 192.0.2.1 is
    TEST-NET-1, never an address of this machine."""
    with pytest.raises(CliError, match=re.escape(error)):
        check_port_free(host, 0)


def test_the_status_table_shows_what_the_feed_dropped(tmp_path):
    """Feed.dropped (payloads beyond 16 MiB in one ingest round) reaches the page's status,
    device or none (a flood of made-up names is one such case)."""
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=str(tmp_path))  # not started: refreshed here
        try:
            dash._refresh_slow(time.monotonic())
            assert "dropped unread" not in dash.gui.status.content
            dash.feed.dropped = 1234  # as the ingest thread counts them
            dash._refresh_slow(time.monotonic())
            assert "1,234 messages dropped unread" in dash.gui.status.content
        finally:
            dash.close()


def test_the_charts_refresh_after_each_round_of_the_feed_not_on_a_clock_of_their_own():
    """Each ingest round that gives the model something (``Feed.fresh``) starts a refresh of the
    charts at once. (A refresh thread on a clock of its own drifts against the feed's: while the
    two tick close together, some refreshes find nothing new and the next ones two rounds.)
    Here the refresh period is 5 s and the rounds are made by hand: each one is followed by a
    refresh long before a 5-s clock would tick again."""
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=None, refresh_hz=0.2)
        called = threading.Event()
        real = dash._refresh_charts

        def spy(last_key):
            called.set()
            return real(last_key)

        dash._refresh_charts = spy
        dash._refresh.start()  # the refresh thread alone: the feed's rounds are made here
        try:
            for i in range(3):
                time.sleep(0.2)
                called.clear()
                dash.feed.fresh.set()  # as the ingest thread does after a round with data
                assert called.wait(2.5), f"round {i}: no chart refresh followed it"
        finally:
            dash.close()
