"""``vdamp dash``: the live web dashboard (viser), subscribed to whatever publishes on ``vdamp/**``.

:class:`Dashboard` is the whole dashboard on a Zenoh session it is given (``vdamp demo`` hosts
one next to the simulator and the estimator). Threads:

- Zenoh fills a ring channel; the ingest thread (:class:`~vdamp_dash.dashboard.feed.Feed`)
  decodes it into the :class:`~vdamp_dash.dashboard.model.DashboardModel`;
- the refresh thread, after each of the feed's rounds (:data:`REFRESH_HZ` times a second at
  most), cuts the selected device and joint's window out of the model, decimates it and
  assigns every chart's data in one ``server.atomic()`` block; it also turns the 3D link, and
  :data:`SLOW_HZ` times a second rewrites the readouts (in the 3D view's batch, with its
  label: the page shows both from the same sample), the status and the banner;
- viser's callbacks validate what the controls ask for with :mod:`vdamp_dash.wire` (an invalid
  value is shown to the tab that typed it, in a notification, and never sent) and hand the
  payload to the :class:`~vdamp_dash.dashboard.feed.Outbox`'s sender thread.
"""

from __future__ import annotations

import argparse
import html
import json
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser
import zenoh

import sim
from vdamp_dash import wire
from vdamp_dash.dashboard import charts, viser_fix, viser_guard
from vdamp_dash.dashboard.access import (
    TOKEN_PARAM,
    Access,
    is_loopback_host,
    new_token,
)
from vdamp_dash.dashboard.coalesce import Coalescer
from vdamp_dash.dashboard.control import ControlLease, device_safety
from vdamp_dash.dashboard.feed import BATCH_BYTES, INGEST_PERIOD_S, Feed, Outbox
from vdamp_dash.dashboard.gui import (
    PROFILE_HELP,
    Gui,
    banner_html,
    build_gui,
    md_text,
    panel_label,
)
from vdamp_dash.dashboard.model import RATE_WINDOW_S, BufferBudget, DashboardModel, clamp_window
from vdamp_dash.dashboard.scene import VpdaScene, build_scene
from vdamp_dash.dashboard.web_flags import (  # (their home: light enough for every command)
    DEFAULT_HOST,
    DEFAULT_PORT,
    MAX_POINTS,
    REFRESH_HZ,
    SCENE_HZ,
    URL_LINE,
    WINDOW_S,
    add_web_arguments,
    check_port_free,
    check_web_arguments,
    recordings_note,
)
from vdamp_dash.errors import CliError

HELP = "the live web dashboard: charts, 3D view and controls of the devices on Zenoh"

log = logging.getLogger("vdamp.dash")

#: slow readouts (text, status, banner, device list) per second
SLOW_HZ = 3.0
#: no sample (estimate) for this long (s): the banner says so
STALE_S = 1.0
#: after a control changed, statuses do not overwrite it for this long (s)
TOUCH_HOLD_S = 3.0
#: a value typed beyond a slider's range waits this long (s) without a keystroke before it is
#: brought into range and sent (an unfinished number, such as the 0 of 0.95)
OUT_OF_RANGE_WAIT_S = 2.0
#: a tab is told at most this often (s) that the page shows a replay, so nothing was sent
REPLAY_NOTE_EVERY_S = 3.0


@dataclass
class Selection:
    """What the charts show; shared by every tab, changed from GUI callbacks."""

    device: str | None = None
    joint: int = 0
    window_s: float = WINDOW_S
    paused: bool = False
    #: "live" (the Zenoh network) or "replay" (the replay's private bus)
    source: str = "live"


def _fmt(x: float, spec: str = ".3g", unit: str = "") -> str:
    if x is None or not math.isfinite(x):
        return "–"
    return f"{x:{spec}}{unit}"


class Dashboard:
    """The dashboard on an open Zenoh session: a viser server, its page and threads.

    Parameters
    ----------
    session : zenoh.Session
        Open session (owned by the caller, closed after :meth:`close`).
    host, port : str, int
        Where the web server listens; ``port=0`` picks a free port. A port in use raises
        :class:`CliError`.
    refresh_hz : float
        Chart refreshes per second.
    scene_hz : float
        3D view updates per second.
    max_points : int
        Points per chart series at most (min/max decimation above).
    window_s : float
        Initial window, s.
    title : str
        Shown in the control panel's title.
    recordings : path, optional
        The recordings folder of the Record button and the session browser.
    token : str, optional
        Every request must carry it (see ``access.py``); bound to a host that is not loopback,
        the dashboard makes one when none is given. :attr:`url` carries it.
    allow_origins : sequence of str
        WebSocket Origins let in besides the dashboard's own address (``--allow-origin``).
    """

    def __init__(
        self,
        session: zenoh.Session,
        *,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        refresh_hz: float = REFRESH_HZ,
        scene_hz: float = SCENE_HZ,
        max_points: int = MAX_POINTS,
        window_s: float = WINDOW_S,
        title: str = "vdamp",
        recordings: str | None = None,
        token: str | None = None,
        allow_origins: tuple[str, ...] = (),
    ) -> None:
        check_port_free(host, port)
        if token is None and not is_loopback_host(host):
            token = new_token()  # never served beyond this machine without a credential
        self.access = Access(token=token, allowed_origins=frozenset(allow_origins))
        self.session = session
        self.refresh_hz = float(refresh_hz)
        self.scene_period = 1.0 / float(scene_hz)
        self._scene_at = -math.inf
        #: the 3D view's next (position, normal force), sent apart from the chart data
        self._pose: tuple[float, float] | None = None
        #: the next readouts (markdown) and the 3D label's (normal force, damping), of one
        #: sample: sent in one batch, which the page applies at once (see _refresh_loop)
        self._label: tuple[str, float, float] | None = None
        self.max_points = int(max_points)
        #: the memory of the live and replay views' buffers together (limits.DASH_BUFFER_BYTES)
        self.budget = BufferBudget()
        self.live_model = DashboardModel(budget=self.budget)
        self.replay_model = DashboardModel(budget=self.budget)
        self._replay_session: zenoh.Session | None = None
        self._replay_feed: Feed | None = None
        viser_fix.install()  # before the server makes its message buffers
        with viser_guard.guarding(self.access):
            self.server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
        if port and self.server.get_port() != port:  # lost a race for the port
            self.server.stop()
            raise CliError(f"port {port} on {host} was taken while starting; try again")
        self.host = host
        self.scene: VpdaScene = build_scene(self.server)
        self.gui: Gui = build_gui(self.server, title)
        self.title = title
        #: the control panel's title as last set: it names the device shown, live or replay
        self.panel_label = panel_label(title, None, "live")
        self._sel = Selection(window_s=clamp_window(window_s))
        self.gui.window.value = self._sel.window_s
        self._sel_lock = threading.RLock()
        #: the live (device, joint) and Estimator controls' values when a replay was shown
        self._live_view: tuple[str | None, int] = (None, 0)
        self._live_config: list[tuple[viser.GuiInputHandle, Any]] = []
        #: a re-estimation of the replay has been steered with the Estimator controls
        self._reestimated = False
        self._touched: dict[str, float] = {}  # kind -> when a user last sent a change of it
        self._shown: dict[str, tuple[str | None, Any]] = {}  # kind -> (device, report) shown
        # id(control) -> the value it last showed from a service or sent: where a refused change
        # goes back to, and how a user's change not sent yet is told (see _show_reported)
        self._settled: dict[int, Any] = {}
        self._settle(*self._synced_controls())
        self._stop = threading.Event()
        # typed and dragged changes of the controls, sent once they settle (see coalesce.py)
        self._coalescer = Coalescer()
        self._changed_at: dict[object, float] = {}  # key -> when a control of it last changed
        self._replay_noted: dict[object, float] = {}  # client id -> its last replay refusal
        # changes waiting to settle: key -> (what to call when it is due, the typed controls it
        # waits for, by id, the tab that typed them)
        self._later_sends: dict[object, tuple[Any, dict[int, Any], Any]] = {}
        self._later_cond = threading.Condition()
        self._later_thread = threading.Thread(
            target=self._later_loop, name="vdamp-dash-controls", daemon=True
        )
        self.outbox = Outbox(session).start()
        #: this dashboard's owner id and its leased references (renewed while a tab is open)
        self.lease = ControlLease()
        #: the feeds' ingest period: a round for each chart refresh
        self._feed_period = min(INGEST_PERIOD_S, 1.0 / self.refresh_hz)
        self.feed = Feed(session, self.live_model, period_s=self._feed_period)
        self._connect()
        self.recording = None
        if _recorder_available():
            from vdamp_dash.dashboard.recording import RecordingControls

            self.recording = RecordingControls(self, recordings)
        self._refresh = threading.Thread(
            target=self._refresh_loop, name="vdamp-dash-refresh", daemon=True
        )
        #: chart refreshes sent so far
        self.refreshes = 0
        self._chart_order = 2
        self._chart_reestimate = False
        #: the window the charts' x axes were made for (see _renew)
        self._chart_window = WINDOW_S

    # ---------------------------------------------------------------- lifecycle
    @property
    def url(self) -> str:
        host = self.host if self.host not in ("0.0.0.0", "::") else "127.0.0.1"
        if ":" in host:
            host = f"[{host}]"
        url = f"http://{host}:{self.server.get_port()}"
        if self.access.token is not None:
            url += f"/?{TOKEN_PARAM}={self.access.token}"
        return url

    def start(self) -> Dashboard:
        self.feed.start()
        self._refresh.start()
        self._later_thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        with self._later_cond:
            self._later_cond.notify()
        if self._later_thread.is_alive():
            self._later_thread.join(timeout=3.0)
        if self._refresh.is_alive():
            self._refresh.join(timeout=3.0)
        if self.recording is not None:
            self.recording.close()
        self.feed.close()
        if self._replay_feed is not None:
            self._replay_feed.close()
        if self._replay_session is not None:
            self._replay_session.close()
        self.outbox.close()
        self.server.stop()

    @property
    def model(self) -> DashboardModel:
        """The model the page shows: live, or the replay's."""
        return self.replay_model if self.selection().source == "replay" else self.live_model

    # ---------------------------------------------------------------- replay view
    def open_replay_session(self) -> zenoh.Session:
        """The replay's private Zenoh session (no network), fed into the replay view."""
        if self._replay_session is None:
            from vdamp_dash.dashboard.recording import isolated_config

            self._replay_session = zenoh.open(isolated_config())
            self._replay_feed = Feed(
                self._replay_session, self.replay_model, period_s=self._feed_period
            ).start()
        return self._replay_session

    def reset_replay_view(self, origin_ns: int | None = None) -> None:
        """Forget what the replay view holds (a new recording is loaded); ``origin_ns`` (the
        recording's start) is then the charts' time 0, after a seek back too."""
        model = DashboardModel(origin_ns=origin_ns, budget=self.budget)
        self.replay_model = model
        if self._replay_feed is not None:
            self._replay_feed.model = model

    def set_source(self, source: str) -> None:
        """Show the live devices (``"live"``) or the replay (``"replay"``).

        Back to live, the device and joint selected before the replay are selected again (if
        the device is still listed), and the Estimator controls, if they steered a
        re-estimation of the replay, show the live estimator's parameters again: those of its
        status, or without one the values the controls had before the replay.
        """
        g = self.gui
        with self._sel_lock:
            if self._sel.source == source:
                return
            if source == "replay":
                self._live_view = (self._sel.device, self._sel.joint)
                self._live_config = [(h, h.value) for h in self._config_controls()]
                self._reestimated = False
            self._sel.source = source
            device, joint = self._live_view if source == "live" else (None, 0)
            if device not in self.model.device_names():
                device = None
            self._sel.device = device
        self._force_refresh = True
        self._sync_devices()
        if source != "live":
            return
        if device is not None:
            if g.device.value != device:
                g.device.value = device  # fires the callback, which lists its joints
            if str(joint) in g.joint.options and g.joint.value != str(joint):
                g.joint.value = str(joint)
        if self._reestimated:
            self._reestimated = False
            est = self.live_model.status_of(device).get("estimator") if device else None
            if est is None or est.status.params is None:  # nothing better to show
                with self.server.atomic():
                    for handle, value in self._live_config:
                        handle.value = value  # (from the program: nothing is sent)
            self._settle(*self._config_controls())  # (what the re-estimation took)
            self._update_estimator_note()
            self._shown.pop("config", None)  # the live estimator's status is news again
        if device is not None:
            self._sync_controls(self.live_model.status_of(device), time.monotonic())

    def __enter__(self) -> Dashboard:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def selection(self) -> Selection:
        with self._sel_lock:
            return Selection(**self._sel.__dict__)

    # ---------------------------------------------------------------- callbacks
    def _connect(self) -> None:
        g = self.gui

        @g.device.on_update
        def _(event: viser.GuiEvent) -> None:
            name = g.device.value
            known = name in self.model.device_names()
            with self._sel_lock:
                self._sel.device = name if known else None
            self._sync_joints()

        @g.joint.on_update
        def _(event: viser.GuiEvent) -> None:
            with self._sel_lock:
                self._sel.joint = int(g.joint.value) if g.joint.value.isdigit() else 0

        @g.window.on_update
        def _(event: viser.GuiEvent) -> None:
            value = clamp_window(float(g.window.value))
            if event.client is not None and value != g.window.value:
                g.window.value = value  # a typed 1000 shows as the 60 s the charts use
            with self._sel_lock:
                self._sel.window_s = value

        @g.pause.on_click
        def _(event: viser.GuiEvent) -> None:
            with self._sel_lock:  # (two quick clicks: the label goes with the state)
                self._sel.paused = paused = not self._sel.paused
                g.pause.label = "Resume" if paused else "Pause"
                g.pause.icon = viser.Icon.PLAYER_PLAY if paused else viser.Icon.PLAYER_PAUSE

        # damping reference: every control sends the whole reference
        @g.profile.on_update
        def _(event: viser.GuiEvent) -> None:
            self._show_profile(g.profile.value)
            if event.client is not None:  # (sent now, replacing a typed change not sent yet)
                self._send_settled(event, "reference", lambda: self.send_reference(event))

        for params in g.profile_params.values():
            for handle in params.values():
                handle.on_update(self._on_reference_control)
        g.only_joint.on_update(self._on_reference_control)
        g.closed_loop.on_update(self._on_closed_loop_control)

        # simulator excitation
        for handle in (g.hold, g.excitation_kind, g.amplitude, g.frequency):
            handle.on_update(self._on_excitation_control)

        # estimator: each control sends its own parameter
        g.variant.on_update(lambda e: self._on_config_control(e, "variant"))
        for name, handle in g.estimator.items():
            handle.on_update(lambda e, name=name: self._on_config_control(e, name))
        for name, handle in g.estimator_log.items():
            handle.on_update(lambda e, name=name: self._on_config_control(e, name))

        @g.reset.on_click
        def _(event: viser.GuiEvent) -> None:
            self._send(event, "config", "Reset not sent", lambda: wire.Config({}, reset=True))

        g.take_control.on_click(self._confirm_take_control)

    def _confirm_take_control(self, event: viser.GuiEvent) -> None:
        """Ask the tab that clicked whether to take control; if so send the controls' reference
        with ``"take": true``."""
        client = event.client
        if client is None:
            return
        device = self.selection().device or "the device"
        with client.gui.add_modal("Take control?") as modal:
            client.gui.add_markdown(
                f"Another controller holds **{md_text(device)}**. Taking control makes it follow "
                "this page's reference; the other controller is told so in the device's status."
            )
            yes = client.gui.add_button("Take control", color="red")
            no = client.gui.add_button("Cancel")

            @yes.on_click
            def _(e: viser.GuiEvent) -> None:
                modal.close()
                self.send_reference(e, take=True)

            @no.on_click
            def _(e: viser.GuiEvent) -> None:
                modal.close()

    def _show_profile(self, profile: str) -> None:
        g = self.gui
        with self.server.atomic():
            for name, params in g.profile_params.items():
                for handle in params.values():
                    handle.visible = name == profile
            g.profile_help.content = PROFILE_HELP.get(profile, "")

    @staticmethod
    def _into_range(handle: Any) -> str | None:
        """A value typed into a slider's number box beyond the slider's range goes to its end,
        as a slider move would (Mantine clamps the box only when it loses focus, after the value
        was sent: the out-of-range value and then the clamped one would both go out). Done when
        the change is sent (:meth:`_send_settled`), not at each keystroke: a partial value put
        back into the box would spoil what is being typed (0 of 0.95 made 0.5). Returns what
        was done, for the tab that typed it (``λ_c: 0 is outside 0.5 to 1; 0.5 sent``), or None
        when the value was in range."""
        if not isinstance(handle, viser.GuiSliderHandle):
            return None
        value = handle.value
        if handle.min <= value <= handle.max:
            return None
        handle.value = _clip_to(handle, value) if value == value else handle.min  # (NaN too)
        return (
            f"{handle.label}: {value:g} is outside {handle.min:g} to {handle.max:g}; "
            f"{handle.value:g} sent"
        )

    @staticmethod
    def _out_of_range(handle: Any) -> bool:
        return isinstance(handle, viser.GuiSliderHandle) and not (
            handle.min <= handle.value <= handle.max
        )

    def _on_reference_control(self, event: viser.GuiEvent) -> None:
        if event.client is None:  # set by the program (a status), not by a user
            return
        owner = next(
            (p for p, params in self.gui.profile_params.items() if event.target in params.values()),
            None,
        )
        if owner is None or owner == self.gui.profile.value:
            self._send_settled(event, "reference", lambda: self.send_reference(event))

    def _on_closed_loop_control(self, event: viser.GuiEvent) -> None:
        if event.client is None:  # set by the program (a status), not by a user
            return

        def make() -> tuple[str, bytes]:
            on = bool(self.gui.closed_loop.value)
            return "", json.dumps({"v": wire.WIRE_VERSION, "closed_loop": on}).encode()

        if not self._send(event, "controller", "Controller not sent", make):
            self._revert(event.target)

    def _on_excitation_control(self, event: viser.GuiEvent) -> None:
        if event.client is not None:
            self._send_settled(event, "excitation", lambda: self.send_excitation(event))

    def _on_config_control(self, event: viser.GuiEvent, name: str) -> None:
        if event.client is not None:
            self._send_settled(event, ("config", name), lambda: self.send_config(event, name))

    @staticmethod
    def _typed(handle: Any) -> bool:
        """Whether a control reports partial values (a slider's number box at each keystroke, a
        drag at each position, a text box at each keystroke)."""
        return isinstance(handle, viser.GuiSliderHandle | viser.GuiTextHandle)

    def _send_settled(self, event: viser.GuiEvent, key: object, send) -> None:
        """``send()`` now for a control that reports only finished values (a dropdown, a
        checkbox); for a typed or dragged one, once it has settled (:mod:`.coalesce`), with the
        control's value then, brought into its slider's range first (:meth:`_into_range`). A
        send now replaces a pending one of the same ``key`` (it sends every control's current
        value)."""
        target = event.target
        with self._later_cond:
            _, typed, _ = self._later_sends.pop(key, (None, {}, None))
            if self._typed(target):
                typed[id(target)] = target
                self._changed_at[key] = time.monotonic()
                self._coalescer.change(key, self._changed_at[key])
                self._later_sends[key] = (send, typed, event.client)
                self._later_cond.notify()
                return
            self._coalescer.cancel(key)
        self._send_now(send, [*typed.values(), target], event.client)

    def _send_now(self, send, controls: list, client: Any = None) -> None:
        """Bring ``controls`` into their sliders' ranges and ``send()``; the tab that typed a
        value beyond a slider (``client``) is told what was sent instead."""
        try:
            moved = [note for handle in controls if (note := self._into_range(handle))]
            send()
            if moved and client is not None:
                client.add_notification(
                    "Brought into the slider's range",
                    "; ".join(moved),
                    color="yellow",
                    auto_close_seconds=8.0,
                )
        except Exception:  # never let one bad send stop the controls
            log.exception("sending a control's change failed")

    def _later_loop(self) -> None:
        """Send the coalesced changes when they are due."""
        while not self._stop.is_set():
            with self._later_cond:
                due = self._coalescer.next_due()
                now = time.monotonic()
                if due is None or due > now:
                    self._later_cond.wait(None if due is None else due - now)
                    continue
                sends = []
                for k in self._coalescer.due(now):
                    send, typed, client = self._later_sends.pop(k)
                    if (
                        any(self._out_of_range(h) for h in typed.values())
                        and now - self._changed_at.get(k, 0.0) < OUT_OF_RANGE_WAIT_S
                    ):
                        # a typed value beyond the slider's range is likely unfinished (the 0
                        # of 0.95, on a page slow to pass keystrokes on): brought into range
                        # and sent only once nothing more is typed for OUT_OF_RANGE_WAIT_S
                        self._later_sends[k] = (send, typed, client)
                        self._coalescer.change(k, now)
                        continue
                    sends.append((send, typed, client))
            for send, typed, client in sends:
                self._send_now(send, list(typed.values()), client)

    # ---------------------------------------------------------------- what the controls send
    def _device_for(self, event: viser.GuiEvent | None, what: str) -> str | None:
        device = self.selection().device
        if device is None:
            self._notify(event, f"{what} not sent", "No device is selected (none publishes yet).")
        return device

    def _notify(self, event: viser.GuiEvent | None, title: str, body: str) -> None:
        log.warning("%s: %s", title, body)
        client = event.client if event is not None else None
        if client is not None:
            client.add_notification(title, body, color="red", auto_close_seconds=8.0)

    def _send(
        self, event: viser.GuiEvent | None, kind: str, what: str, make, slot: object = None
    ) -> bool:
        """Build a message with ``make()``; on WireError/ValueError notify and send nothing."""
        device = self._device_for(event, what.split(" not")[0])
        if device is None:
            return False
        if self.selection().source == "replay":
            # the replay's device is a name in a file: a live device of that name (if there is
            # one) is not the one shown, so nothing goes on the wire
            also = ", or tick re-estimate to re-estimate the replay" if kind == "config" else ""
            body = (
                f"The page shows a replay of {device}: changes go to live devices only. "
                f"Press Back to live first{also}."
            )
            client_id = getattr(event, "client_id", None)
            now = time.monotonic()
            if now - self._replay_noted.get(client_id, -math.inf) >= REPLAY_NOTE_EVERY_S:
                self._replay_noted[client_id] = now
                self._notify(event, what, body)  # (once in a while: arrow keys repeat)
            target = getattr(event, "target", None)
            if target is not None:
                self._revert(target)  # (the profile too: nothing was sent)
            self._shown.pop(kind, None)  # show the replay's settings again
            return False
        try:
            message = make()
            if kind in ("excitation", "controller"):
                key, payload = message
            else:
                key, payload = wire.key(kind, device), wire.encode(message)
        except (wire.WireError, ValueError, OverflowError) as exc:  # (10 ** 400: OverflowError)
            self._notify(event, what, str(exc))
            self._shown.pop(kind, None)  # show the device's settings again
            return False
        if kind in ("excitation", "controller"):
            key = wire.key_pattern(kind, device)
        self.outbox.put(key, payload, None if slot is None else (key, slot))
        self._touched[kind] = time.monotonic()
        self._shown.pop(kind, None)  # show the next report, whether or not the device took it
        return True

    def reference_from_controls(self, take: bool = False) -> wire.Reference:
        """The reference the controls describe, leased under this dashboard's owner id
        (raises WireError / ValueError if invalid)."""
        g = self.gui
        profile = g.profile.value
        params: dict[str, Any] = {}
        for name, handle in g.profile_params[profile].items():
            if name == "values":
                params[name] = _parse_values(handle.value)
            else:
                params[name] = float(handle.value)
        joint = None
        dev = self.model.devices.get(self.selection().device or "")
        if g.only_joint.value and dev is not None and dev.joints > 1:
            joint = self.selection().joint
        return self.lease.lease(wire.Reference(profile, params, joint), take)

    def send_reference(self, event: viser.GuiEvent | None = None, take: bool = False) -> bool:
        sent: list[wire.Reference] = []

        def make() -> wire.Reference:
            sent.append(self.reference_from_controls(take))
            return sent[-1]

        ok = self._send(event, "reference", "Reference not sent", make)
        device = self.selection().device
        if ok and sent and device is not None:
            self.lease.sent(device, sent[-1], time.monotonic())
        g = self.gui
        params = [h for p in g.profile_params.values() for h in p.values()]
        if ok:
            self._settle(g.profile, *params)
        elif event is not None and any(event.target is h for h in params):
            self._revert(event.target)  # (a profile picked stays, to have its values set)
        return ok

    # ---------------------------------------------------------------- controls and reports
    def _synced_controls(self) -> list[viser.GuiInputHandle]:
        """The controls that show what the services report (and send what a user sets)."""
        g = self.gui
        return [
            g.profile,
            *(h for p in g.profile_params.values() for h in p.values()),
            *self._excitation_controls(),
            g.variant,
            *g.estimator.values(),
            *g.estimator_log.values(),
        ]

    def _config_controls(self) -> tuple[viser.GuiInputHandle, ...]:
        g = self.gui
        return (g.variant, *g.estimator.values(), *g.estimator_log.values())

    def _excitation_controls(self) -> tuple[viser.GuiInputHandle, ...]:
        g = self.gui
        return (g.hold, g.excitation_kind, g.amplitude, g.frequency)

    def _settle(self, *handles: viser.GuiInputHandle) -> None:
        for h in handles:
            self._settled[id(h)] = h.value

    def _revert(self, handle: viser.GuiInputHandle) -> None:
        """Put a control whose value was refused back to its last settled value."""
        if id(handle) in self._settled:
            handle.value = self._settled[id(handle)]

    def _show_reported(self, handle: viser.GuiInputHandle, value: Any, differs: bool) -> None:
        """Put a service's reported ``value`` on ``handle`` (if it ``differs`` from what the
        control shows), unless a user's change of this control is in flight: the control then
        holds a value the dashboard neither showed nor sent (viser stores a tab's new value
        before the control's callback sends it; showing the report then would have the
        callback send the report back)."""
        if handle.value != self._settled.get(id(handle), handle.value):
            return
        if differs:
            handle.value = value
        self._settled[id(handle)] = handle.value

    def _current_excitation(self) -> dict[str, Any]:
        device = self.selection().device
        status = self.model.status_of(device).get("sim") if device else None
        current = status.status.extra.get("excitation") if status is not None else None
        return dict(current) if isinstance(current, dict) else sim.Excitation().to_dict()

    def excitation_from_controls(self) -> dict[str, Any]:
        """The excitation change the controls describe, validated against the current one."""
        g = self.gui
        current = self._current_excitation()
        freq = float(g.frequency.value)
        change: dict[str, Any] = {"amplitude": float(g.amplitude.value)}
        kind = "hold" if g.hold.value else g.excitation_kind.value
        change["kind"] = kind
        if kind == "sine":
            change["frequency"] = freq
        elif kind in ("manual", "chirp"):
            change["f_max"] = freq
            change["f_min"] = min(float(current.get("f_min", 0.2)), freq)
        sim.Excitation.from_dict({**current, **change})  # ValueError naming the field
        return change

    def send_excitation(self, event: viser.GuiEvent | None = None) -> bool:
        def make() -> tuple[str, bytes]:
            change = self.excitation_from_controls()
            payload = json.dumps({"v": wire.WIRE_VERSION, **change}, separators=(",", ":"))
            return "", payload.encode()

        ok = self._send(event, "excitation", "Excitation not sent", make)
        if ok:
            self._settle(*self._excitation_controls())
        elif event is not None and any(event.target is h for h in self._excitation_controls()):
            self._revert(event.target)
        return ok

    def config_value(self, name: str) -> Any:
        """The value of estimator parameter ``name`` on its control."""
        g = self.gui
        if name == "variant":
            return g.variant.value
        if name in g.estimator_log:
            return float(10.0 ** float(g.estimator_log[name].value))
        value = g.estimator[name].value
        return int(round(value)) if name == "order" else float(value)

    def send_config(self, event: viser.GuiEvent | None, name: str) -> bool:
        rec = self.recording
        if self.selection().source == "replay" and rec is not None and rec.reestimating:
            rec.update_reestimation(event)  # the controls re-estimate the replay
            self._reestimated = True
            self._update_estimator_note()
            return True
        ok = self._send(
            event,
            "config",
            f"{name} not sent",
            lambda: wire.Config({name: self.config_value(name)}),
            slot=name,  # a change of another parameter must not replace this one
        )
        if ok:
            self._settle(self._control_of(name))
        else:  # put the control back where it was valid
            self._revert(self._control_of(name))
        self._update_estimator_note()
        return ok

    def _control_of(self, name: str) -> viser.GuiInputHandle:
        g = self.gui
        if name == "variant":
            return g.variant
        return g.estimator_log.get(name) or g.estimator[name]

    def _update_estimator_note(self) -> None:
        rho, p0 = self.config_value("rho"), self.config_value("p0")
        self.gui.estimator_note.content = f"ρ = {rho:.3g} · P(0) = {p0:.3g} I"

    # ---------------------------------------------------------------- refresh
    def _refresh_loop(self) -> None:
        """Charts after each round of the feed shown, at most ``refresh_hz`` times a second; the 3D
        view half a period later, in a batch of its own.

        The charts follow the feed's rounds (:attr:`Feed.fresh`) instead of a clock of their own:
        two clocks of about the same rate drift against each other, and while their ticks are
        close together some refreshes find no new data and the next ones find two rounds, so the
        page gets its updates unevenly (a page that makes only a few more frames than it gets
        updates then shows two updates in one frame and none in the next).

        The page applies a batch of GUI-only messages (chart data) at once, but holds any batch
        that touches the 3D scene, and everything queued behind it, until its next WebGL frame.
        Sent together, the charts would refresh only as fast as the browser renders 3D frames
        (a few a second without a GPU); sent apart, the charts keep their rate and the 3D view
        takes the frames the browser can render.
        """
        period = 1.0 / self.refresh_hz
        last = -math.inf
        next_slow = time.monotonic()
        last_key: tuple | None = None
        while not self._stop.is_set():
            feed = self.feed if self.selection().source == "live" else self._replay_feed
            if feed is None:
                self._stop.wait(period)
            else:  # (a period at most: the readouts and the banner go on without data)
                feed.fresh.wait(period)
                feed.fresh.clear()
            # charts drawn at most refresh_hz times a second (a feed ingests more often than a
            # slow refresh)
            if self._stop.wait(max(0.0, last + 0.9 * period - time.monotonic())):
                break
            now = time.monotonic()
            try:
                drawn = self.refreshes
                last_key = self._refresh_charts(last_key)
                if self.refreshes != drawn:
                    last = now
                if now >= next_slow:
                    next_slow = now + 1.0 / SLOW_HZ
                    self._refresh_slow(now)
            except Exception:  # never let one bad refresh stop the page
                log.exception("refresh failed")
            pose, self._pose = self._pose, None
            label, self._label = self._label, None
            if (pose or label) and not self._stop.wait(
                max(0.0, now + period / 2 - time.monotonic())
            ):
                try:
                    with self.server.atomic():
                        if pose is not None:
                            self.scene.update(*pose)
                        if label is not None:
                            # the readouts with the label: a batch that touches the scene
                            # waits for the page's next 3D frame, and the readouts sent
                            # apart were drawn at once, beside the label of an older sample
                            # (F_n 0 N and "normal force 250 N" in one frame)
                            readouts_md, force, damping = label
                            self.gui.readouts.content = readouts_md
                            self.scene.update_label(force, damping)
                except Exception:
                    log.exception("3D view update failed")

    def _renew(self, data: dict[str, tuple] | None, window_s: float) -> None:
        """Every chart made anew for a window of ``window_s`` seconds, with its series of now
        and ``data`` (else the data it shows): a chart's x axis is fixed to its window
        (``charts.scales``), and viser's uPlot component takes a changed scale only in a chart
        made anew."""
        self._chart_window = window_s
        with self.server.atomic():
            for name, old in list(self.gui.charts.items()):
                arrays = old.data if data is None else data[name]
                self._replace_chart(name, self._series_of(name), data=arrays)

    def _series_of(self, name: str) -> tuple:
        """Chart ``name``'s series as the dashboard has them now."""
        if name == "damping":
            return charts.damping_series(self._chart_reestimate)
        if name == "weights":
            return charts.coefficient_series(self._chart_order)
        return charts.SPEC_OF[name].series

    def _refresh_charts(self, last_key: tuple | None) -> tuple | None:
        if not self.server.get_clients():  # nobody looks: a tab that connects gets the next one
            return None
        sel = self.selection()
        renew = sel.window_s != self._chart_window
        model = self.model
        reestimate = (
            sel.source == "replay" and self.recording is not None and self.recording.reestimating
        )
        with model.lock:
            dev = model.devices.get(sel.device) if sel.device else None
            if dev is None:
                return last_key
            joint = min(sel.joint, dev.joints - 1)
            key = (id(model), sel.device, joint, sel.window_s, reestimate, dev.samples.total,
                   dev.estimates.total)  # fmt: skip
            if key == last_key and not self.__dict__.pop("_force_refresh", False) and not renew:
                return last_key
            win = dev.window(joint, sel.window_s, self.max_points)
        r = win.readouts
        now = time.monotonic()
        scene = now - self._scene_at >= self.scene_period
        if scene:
            self._scene_at = now
        if scene:
            self._pose = (r.position, r.normal_force)  # sent by the loop, apart from the charts
        if sel.paused:
            if renew:  # with what they show
                self._renew(None, sel.window_s)
            return key
        # the re-estimate is drawn once there is one (a chart's series are fixed for its life)
        reestimate = reestimate and bool(np.isfinite(win.e_y[:, 7]).any())
        data = charts.chart_data(
            win, reestimate, *_controller_model_of(model.status_of(sel.device), joint)
        )
        order = len(data["weights"]) - 1
        if renew:
            self._chart_reestimate, self._chart_order = reestimate, order
            self._renew(data, sel.window_s)
            self.refreshes += 1
            return key
        with self.server.atomic():
            if reestimate != self._chart_reestimate:
                self._replace_chart("damping", charts.damping_series(reestimate))
                self._chart_reestimate = reestimate
            if order != self._chart_order:
                self._replace_chart("weights", charts.coefficient_series(order))
                self._chart_order = order
            for name, arrays in data.items():
                charts.set_data(self.gui.charts[name], arrays)
        self.refreshes += 1
        return key

    def _replace_chart(self, name: str, series: tuple, data: tuple | None = None) -> None:
        """A new chart with ``series`` (and ``data``, else empty) where chart ``name`` was (see
        ``charts.add_chart``)."""
        old = self.gui.charts[name]
        order = old.order
        old.remove()
        with self.gui.chart_tab:
            self.gui.charts[name] = charts.add_chart(
                self.server.gui,
                charts.SPEC_OF[name],
                series,
                order=order,
                data=data,
                window_s=self._chart_window,
            )

    def _refresh_slow(self, now: float) -> None:
        self._sync_devices()
        sel = self.selection()
        g = self.gui
        with self.model.lock:
            dev = self.model.devices.get(sel.device) if sel.device else None
            statuses = self.model.status_of(sel.device) if sel.device else {}
            info = readouts = None
            if dev is not None:
                readouts = dev.readouts(min(sel.joint, dev.joints - 1), sel.window_s)
                info = {
                    "joints": dev.joints,
                    "rate": dev.rate_hz(now),
                    "latency": dev.latency_ms if sel.source == "live" else math.nan,
                    "counts": dict(dev.counts),
                    "sample_age": None if dev.last_sample_at is None else now - dev.last_sample_at,
                    "estimate_age": None
                    if dev.last_estimate_at is None
                    else now - dev.last_estimate_at,
                }
            rejected, last_error = self.model.rejected, self.model.last_error
        feed = self.feed if sel.source == "live" else self._replay_feed
        dropped = feed.dropped if feed is not None else 0
        feed_period = feed.period_s if feed is not None else self._feed_period
        with self.server.atomic():
            label = panel_label(self.title, sel.device, sel.source)
            if label != self.panel_label:
                self.panel_label = label
                self.server.gui.set_panel_label(label)
            self._update_banner(sel, info, statuses)
            g.excitation_folder.visible = "sim" in statuses
            g.closed_loop.visible = "sim" in statuses
            g.only_joint.visible = info is not None and info["joints"] > 1
            if readouts is not None:
                # the readouts and the 3D label go in the 3D view's batch (see _refresh_loop)
                self._label = (
                    _readouts_md(readouts, sel, info),
                    readouts.normal_force,
                    readouts.damping,
                )
            g.status.content = _status_md(
                info, statuses, rejected, last_error, now, dropped, feed_period
            )
        if sel.source == "live":  # (a replay's recorded settings are not the live devices')
            self._sync_controls(statuses, now)
            self._show_control(sel.device, statuses)
        self._renew_leases(now)
        if self.recording is not None:
            self.recording.refresh()

    def _show_control(self, device: str | None, statuses: dict) -> None:
        """Who controls the device shown, its lease and limits; the Take control button when
        another controller holds it."""
        g = self.gui
        extra = device_safety(statuses) if device is not None else None
        if extra is None or device is None:
            g.control.content, g.take_control.visible = "", False
            return
        self.lease.observe(device, extra)
        with self.server.atomic():
            g.control.content = self.lease.describe(device, extra)
            g.take_control.visible = self.lease.held_by_other(extra) is not None

    def _renew_leases(self, now: float) -> None:
        """Renew this dashboard's leased references while a tab is open."""
        for device, ref in self.lease.due(now, tab_open=bool(self.server.get_clients())):
            self.outbox.put(wire.reference_key(device), ref.to_json())

    def _update_banner(self, sel: Selection, info: dict | None, statuses: dict) -> None:
        g = self.gui
        level, text = None, ""
        names = self.model.device_names()
        if not names:
            level, text = (
                "error",
                (
                    "<b>No device is publishing on vdamp/**.</b> Start one (<code>vdamp sim</code>), "
                    "or run <code>vdamp demo</code>."
                ),
            )
        elif info is None:
            level, text = (
                "warning",
                f"<b>{sel.device or 'The device'}</b> has not sent a sample yet.",
            )
        elif info["sample_age"] is None or info["sample_age"] > STALE_S:
            level, text = (
                "error",
                (
                    f"<b>No sample from {sel.device}</b> for {info['sample_age']:.1f} s: "
                    "is the device still running?"
                ),
            )
        elif info["estimate_age"] is None or info["estimate_age"] > STALE_S:
            age = info["estimate_age"]
            since = "yet" if age is None else f"for {age:.1f} s"
            level, text = (
                "warning",
                (
                    f"<b>No estimator answers for {sel.device}</b> (no estimate {since}). "
                    "Start one: <code>vdamp estimator</code>."
                ),
            )
        if sel.source == "replay":  # the live banners do not apply to a replay
            rec = self.recording
            name = rec.loaded if rec is not None else None
            level, text = (
                "info",
                (
                    f"<b>Replay</b> of <code>{html.escape(str(name))}</code>. The live devices "
                    "keep running: "
                    "<i>Back to live</i> under Recording and replay."
                ),
            )
        if sel.paused:
            note = "<b>Paused</b>: the charts are frozen; data keep arriving. Press Resume."
            text = f"{text}<br>{note}" if text else note
            level = level or "info"
        if level is None:
            g.banner.visible = False
        else:
            g.banner.content = banner_html(level, text)
            g.banner.visible = True

    def _sync_devices(self) -> None:
        names = self.model.device_names()
        g = self.gui
        options = tuple(names) if names else ("—",)
        if tuple(g.device.options) != options:
            g.device.options = options
        with self._sel_lock:
            current = self._sel.device
        if current not in names and names:
            g.device.value = names[0]  # fires the callback, which selects it
            with self._sel_lock:
                self._sel.device = names[0]
        g.device.visible = len(names) > 1 or not names
        self._sync_joints()

    def _sync_joints(self) -> None:
        g = self.gui
        sel = self.selection()
        dev = self.model.devices.get(sel.device or "")
        joints = dev.joints if dev is not None else 1
        options = tuple(str(j) for j in range(joints))
        if tuple(g.joint.options) != options:
            g.joint.options = options
            if sel.joint >= joints:
                g.joint.value = "0"
                with self._sel_lock:
                    self._sel.joint = 0
        g.joint.visible = joints > 1

    def _sync_controls(self, statuses: dict, now: float) -> None:
        """Show on the controls what the services say they use (unless a user just changed it)."""
        sel = self.selection()
        device = sel.device
        sim_status = statuses.get("sim")
        if sim_status is not None:
            extra = sim_status.status.extra
            ref = reported_reference(extra, sel.joint)
            if isinstance(ref, dict) and self._status_news("reference", device, ref, now):
                self._set_reference_controls(ref)
            exc = extra.get("excitation")
            if isinstance(exc, dict) and self._status_news("excitation", device, exc, now):
                self._set_excitation_controls(exc)
            loop = (extra.get("controller") or {}).get("closed_loop")
            if isinstance(loop, bool) and self._status_news("controller", device, loop, now):
                self.gui.closed_loop.value = loop  # (another tab may have switched it)
        est_status = statuses.get("estimator")
        if est_status is not None and est_status.status.params is not None:
            params = est_status.status.params
            if self._status_news("config", device, params, now):
                self._set_config_controls(params)

    def _status_news(self, kind: str, device: str | None, reported: Any, now: float) -> bool:
        """Whether the controls of ``kind`` should now show what a service ``reported``.

        Only news is shown: a report that differs from the one the controls last showed for
        this device, or any report once the user has sent a change of ``kind`` (so a device
        that refused or missed it is shown as it is). Never within TOUCH_HOLD_S of the user's
        last change. A level check ("controls differ from the report") would race with a
        user's change: viser sets a control's value before its callback sends the change, and
        a refresh in between would put the stale report back and have the callback send that.
        """
        if now - self._touched.get(kind, -1e9) <= TOUCH_HOLD_S:
            return False
        if self._shown.get(kind) == (device, reported):
            return False
        self._shown[kind] = (device, reported)
        return True

    def _set_reference_controls(self, ref: dict) -> None:
        g = self.gui
        profile = ref.get("profile")
        if profile not in g.profile_params:
            return
        show = self._show_reported
        with self.server.atomic():
            show(g.profile, profile, g.profile.value != profile)
            if g.profile.value != profile:
                return  # a user's choice of profile is in flight
            for name, handle in g.profile_params[profile].items():
                value = ref.get(name, wire.EQ31_DEFAULTS.get(name) if profile == "eq31" else None)
                if value is None:
                    continue
                if name == "values":
                    text = ", ".join(f"{v:g}" for v in value)
                    try:
                        differs = _parse_values(handle.value) != tuple(float(v) for v in value)
                    except ValueError:
                        differs = True
                    show(handle, text, differs)
                elif isinstance(value, int | float):
                    show(handle, _clip_to(handle, float(value)), abs(handle.value - value) > 1e-9)

    def _set_excitation_controls(self, exc: dict) -> None:
        g = self.gui
        kind = exc.get("kind")
        show = self._show_reported
        with self.server.atomic():
            show(g.hold, kind == "hold", (kind == "hold") != g.hold.value)
            if kind in ("manual", "sine", "chirp"):
                show(g.excitation_kind, kind, g.excitation_kind.value != kind)
            amp = exc.get("amplitude")
            if isinstance(amp, int | float):
                show(
                    g.amplitude,
                    _clip_to(g.amplitude, float(amp)),
                    abs(g.amplitude.value - amp) > 1e-9,
                )
            kind = kind if kind != "hold" else g.excitation_kind.value
            freq = exc.get("frequency" if kind == "sine" else "f_max")
            if isinstance(freq, int | float):
                show(
                    g.frequency,
                    _clip_to(g.frequency, float(freq)),
                    abs(g.frequency.value - freq) > 1e-9,
                )

    def _set_config_controls(self, params: Any) -> None:
        g = self.gui
        show = self._show_reported
        with self.server.atomic():
            variant = params.get("variant")
            if variant in wire.VARIANTS:
                show(g.variant, variant, g.variant.value != variant)
            for name, handle in g.estimator.items():
                value = params.get(name)
                if isinstance(value, int | float):
                    show(handle, _clip_to(handle, float(value)), abs(handle.value - value) > 1e-12)
            for name, handle in g.estimator_log.items():
                value = params.get(name)
                if isinstance(value, int | float) and value > 0:
                    exp = math.log10(value)
                    show(handle, _clip_to(handle, exp), abs(handle.value - exp) > 1e-6)
            self._update_estimator_note()


def reported_reference(extra: Any, joint: int) -> dict | None:
    """The reference of ``joint`` in a simulator's status ``extra``: ``references[joint]`` (one
    profile per joint), else ``reference`` (the profile every joint follows; ``null`` when
    they differ). None when the status says neither."""
    refs = extra.get("references")
    if isinstance(refs, list) and 0 <= joint < len(refs) and isinstance(refs[joint], dict):
        return refs[joint]
    ref = extra.get("reference")
    return ref if isinstance(ref, dict) else None


def _recorder_available() -> bool:
    try:
        import vdamp_dash.dashboard.recording  # noqa: F401
        import vdamp_dash.recording.recorder  # noqa: F401
    except ImportError:
        return False
    return True


def _clip_to(handle: viser.GuiSliderHandle, value: float) -> float:
    return min(handle.max, max(handle.min, value))


def _parse_values(text: str) -> tuple[float, ...]:
    """``"2, 4, 3"`` -> (2.0, 4.0, 3.0); raises ValueError naming the field."""
    parts = [p for p in text.replace(";", ",").replace(" ", ",").split(",") if p]
    if not parts:
        raise ValueError("values: give one or more dampings, e.g. 2, 4, 3")
    try:
        return tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"values: {text!r} is not a list of numbers, e.g. 2, 4, 3") from None


def _readouts_md(r, sel: Selection, info: dict | None) -> str:
    w = ", ".join(f"{v:.4g}" for v in r.weights) or "–"
    joint = f" · joint {sel.joint}" if info and info["joints"] > 1 else ""
    return (
        f"**NRMSE** {_fmt(r.nrmse, '.2f', ' %')} · **damping error** mean "
        f"{_fmt(r.damping_err_mean, '.1f', ' %')}, max {_fmt(r.damping_err_max, '.1f', ' %')} "
        f"(last {sel.window_s:g} s{joint})  \n"
        f"**D̂** {_fmt(r.damping, '.3f')} ± {_fmt(r.damping_std, '.3f')} N m s/rad "
        f"(reference {_fmt(r.damping_ref, '.3f')}) · **λ** {_fmt(r.forgetting, '.4f')}  \n"
        f"**w** [{w}] · **F_n** {_fmt(r.normal_force, '.0f', ' N')}"
    )


def _silent(age: float) -> str:
    return f"*silent {age:.0f} s*"


def _dropped_note(dropped: int, period_s: float) -> str:
    return (
        f"dashboard: {dropped:,} messages dropped unread (more than "
        f"{BATCH_BYTES >> 20} MiB arrived within {period_s * 1000:.0f} ms)"
    )


def _controller_model_of(statuses: dict, joint: int = 0) -> tuple[float, tuple[float, float]]:
    """The device's largest normal force and the viscous terms ``C_p, C_a`` its controller's law
    uses at ``joint``, from its simulator's status: ``extra.controller.law_params`` where given
    (:func:`sim.control.controller_report`: the identified ones in closed loop), else the
    nominal ones of eq. 25, the plant's ``params`` times ``1 + model_error_*``; the
    :mod:`.charts` defaults for what it does not say."""
    entry = statuses.get("sim")
    params = entry.status.params if entry is not None else None
    params = params if isinstance(params, dict) else {}

    def real(value: object) -> bool:
        return (
            isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        )

    def number(name: str, default: float, positive: bool = True) -> float:
        value = params.get(name)
        ok = real(value) and (value > 0 if positive else value > -1)
        return float(value) if ok else default

    f_max = number("F_max", charts.F_MAX_DEFAULT)
    extra = getattr(entry.status, "extra", None) if entry is not None else None
    ctl = extra.get("controller") if isinstance(extra, Mapping) else None
    law = ctl.get("law_params") if isinstance(ctl, Mapping) else None
    row = law[joint] if isinstance(law, list) and 0 <= joint < len(law) else None
    if isinstance(row, list) and len(row) == 4:
        c_p, c_a = row[0], row[1]
        if all(real(v) and v >= 0 for v in (c_p, c_a)):
            return f_max, (float(c_p), float(c_a))
    c_p = number("C_p", charts.C_P_DEFAULT) * (1 + number("model_error_C_p", 0.0, False))
    c_a = number("C_a", charts.C_A_DEFAULT) * (1 + number("model_error_C_a", 0.0, False))
    return f_max, (c_p, c_a)


def _status_md(
    info: dict | None,
    statuses: dict,
    rejected: int,
    last_error: str | None,
    now: float,
    dropped: int = 0,
    feed_period_s: float = INGEST_PERIOD_S,
) -> str:
    """The status table at ``now`` (``time.monotonic()``): a source that has gone silent says
    so (the dashboard's sample rate after :data:`RATE_WINDOW_S`, a service's status after
    :data:`STATUS_STALE_S`) instead of showing its last rate and latency as live. ``dropped``:
    messages the feed dropped unread (:attr:`Feed.dropped`), said in a note when there are any;
    ``feed_period_s``: the feed's ingest period (:attr:`Feed.period_s`)."""
    if info is None and not statuses:
        return "*no device yet*" + (
            f"\n\n⚠ {_dropped_note(dropped, feed_period_s)}" if dropped else ""
        )
    rows = ["| from | Hz | latency ms | drops | rejected |", "|---|--:|--:|--:|--:|"]
    if info is not None:
        c = info["counts"]
        age = info["sample_age"]
        if age is not None and age > RATE_WINDOW_S:
            rate, latency = f"0 · {_silent(age)}", "–"
        else:
            rate, latency = _fmt(info["rate"], ".0f"), _fmt(info["latency"], ".1f")
        rows.append(f"| dashboard | {rate} | {latency} | {c['gaps']} | {rejected} |")
    for name in sorted(statuses):
        entry = statuses[name]
        st = entry.status
        lat = st.latency_ms or {}
        latency = (
            f"{_fmt(lat.get('p50', math.nan), '.2f')}/{_fmt(lat.get('p99', math.nan), '.1f')}"
            if lat
            else "–"
        )
        rate = _fmt(st.rate_hz, ".0f")
        if entry.stale(now):  # its last figures are not live
            rate, latency = _silent(entry.age(now)), "–"
        drops = sum(st.counts.get(k, 0) for k in ("dropped", "missing"))
        rejected_n = st.counts.get("rejected", 0)
        rows.append(f"| {md_text(name)} | {rate} | {latency} | {drops} | {rejected_n} |")
    notes = []
    for name in sorted(statuses):
        err = statuses[name].status.last_error
        if err:
            notes.append(f"{name}: {err}")
    sim_entry = statuses.get("sim")
    ctl = (sim_entry.status.extra or {}).get("controller") if sim_entry is not None else None
    if isinstance(ctl, dict) and isinstance(ctl.get("status"), list):
        modes = [str(x) for x in ctl["status"]]
        shown = (
            modes[0]
            if len(set(modes)) == 1
            else "; ".join(f"joint {j}: {m}" for j, m in enumerate(modes))
        )
        notes.append(f"damping controller: {md_text(shown)}")
    if last_error:
        notes.append(f"dashboard: {last_error}")
    if dropped:
        notes.append(_dropped_note(dropped, feed_period_s))
    text = "\n".join(rows)
    if notes:
        # (from the wire: shown as text, never as the HTML or markdown it may hold)
        text += "\n\n" + "  \n".join(f"⚠ {md_text(n[:160])}" for n in notes[-3:])
    text += (
        "\n\n*latency: a service's p50/p99; the dashboard's is now − sample stamp. "
        "drops: samples lost (seq gaps, queue overflows). silent: nothing (no sample, no "
        "status) for that long.*"
    )
    return text


# -------------------------------------------------------------------- command line
def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vdamp_dash.live.zenoh_conf import add_zenoh_arguments

    add_web_arguments(parser)
    add_zenoh_arguments(parser)


def dashboard_from_args(session: zenoh.Session, args: argparse.Namespace, title: str = "vdamp"):
    return Dashboard(
        session,
        host=args.host,
        port=args.port,
        refresh_hz=args.refresh,
        scene_hz=args.scene_hz,
        max_points=args.max_points,
        window_s=args.window,
        title=title,
        recordings=args.recordings,
        token=args.token,
        allow_origins=tuple(args.allow_origin),
    )


def run(args: argparse.Namespace) -> int:
    from vdamp_dash.dashboard import model
    from vdamp_dash.live.service import compile_kernels, settle, stop_on_signals
    from vdamp_dash.live.zenoh_conf import open_session

    check_web_arguments(args)
    check_port_free(args.host, args.port)
    logging.basicConfig(
        level=logging.WARNING, format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    # (compiled at a page's first chart, it would hold up the feed for a second or more)
    compile_kernels("vdamp dash", {"the charts": model.compile_kernels})
    stop = threading.Event()
    with open_session(args) as session, stop_on_signals(stop):
        with dashboard_from_args(session, args) as dash:
            settle()  # (the final garbage collection then takes no second of the stop)
            print(
                f"{URL_LINE['dash']}{dash.url}  (listening to vdamp/**; Ctrl-C to stop)\n"
                f"  {recordings_note(args)}",
                flush=True,
            )
            while not stop.wait(0.5):
                pass
    return 0
