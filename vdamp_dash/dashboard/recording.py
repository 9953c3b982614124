"""Recording and replay on the page: a Record button, a session browser, upload, replay controls.

- **Record** starts a :class:`vdamp_dash.recording.recorder.Recorder` on the dashboard's Zenoh session,
  into the recordings folder; the page shows the file's name, duration and size while it runs.
- The **session browser** lists that folder only (:func:`vdamp_dash.recording.catalogue.list_recordings`);
  a name chosen in a browser is resolved with :func:`vdamp_dash.recording.catalogue.resolve_recording`, which
  reaches no other file. **Upload** takes an ``.mcap`` file of at most
  :data:`vdamp_dash.recording.catalogue.MAX_UPLOAD_BYTES` (256 MiB), refused as soon as a tab announces a
  larger (or empty) one (:class:`vdamp_dash.dashboard.uploads.UploadGuard`), checked and saved
  by :func:`vdamp_dash.recording.catalogue.validate_upload`.
- **Replay** plays the chosen recording with a :class:`vdamp_dash.recording.player.ReplayController` on a
  Zenoh session of its own, with no network (no listen, no connect, no scouting): the replayed
  messages reach the dashboard's replay view and nothing else, so they never mix with the live
  devices of the same name, and the live estimator never sees them. The charts switch to the
  replay; the live data keep arriving underneath (**Back to live**).
- **Re-estimate** runs the estimator on the replayed samples with the parameters on the
  Estimator controls (the replay publishes the answers on ``vdamp/D/reestimate``), drawn on the
  damping chart beside the recorded estimate. While it is on, the Estimator controls change the
  re-estimation, not the live estimator.
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from typing import TYPE_CHECKING, Any

import viser
import zenoh

from estimator import EstimatorParams
from vdamp_dash.dashboard.gui import md_code, md_text
from vdamp_dash.dashboard.uploads import UploadGuard, take_upload
from vdamp_dash.recording.catalogue import (
    MAX_UPLOAD_BYTES,
    binary_size,
    check_upload_size,
    list_recordings,
    resolve_recording,
    validate_upload,
)
from vdamp_dash.recording.player import ReplayController
from vdamp_dash.recording.recorder import (
    Recorder,
    RecorderError,
    human_bytes,
    recordings_folder,
)

if TYPE_CHECKING:
    from vdamp_dash.dashboard.app import Dashboard

log = logging.getLogger("vdamp.dash")

#: how often the session browser looks at the folder again (s)
LIST_EVERY_S = 2.0
SPEEDS = {"0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "5×": 5.0, "10×": 10.0, "max": 0.0}
_NONE = "—"


def isolated_config() -> zenoh.Config:
    """A Zenoh configuration that talks to nobody: the replay's private bus."""
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    return conf


class RecordingControls:
    """The "Recording and replay" folder of the page and what its controls do.

    Parameters
    ----------
    dash : Dashboard
        The dashboard (its session records; its replay view shows the replay).
    folder : path, optional
        The recordings folder (default :func:`vdamp_dash.recording.recorder.recordings_folder`).
    """

    def __init__(self, dash: Dashboard, folder: str | os.PathLike[str] | None = None) -> None:
        self.dash = dash
        self.folder = recordings_folder(folder)
        self.recorder: Recorder | None = None
        self.controller: ReplayController | None = None
        self.loaded: str | None = None
        self._lock = threading.Lock()  # starting and stopping the recorder
        self._list_lock = threading.Lock()  # listing the folder (the refresh, a button)
        self._listed_at = -math.inf
        self._infos: dict[str, Any] = {}
        #: what the last listing found of each file, by its size and mtime (see list_recordings)
        self._list_cache: dict[str, Any] = {}
        self._lister: threading.Thread | None = None  # the listing under way off the refresh
        self._last_saved = ""
        gui = dash.server.gui
        with dash.gui.recording_folder:
            self.record = gui.add_button(
                "Record", icon=viser.Icon.PLAYER_RECORD, color="red", hint="vdamp/** to MCAP"
            )
            self.record_info = gui.add_markdown(f"*not recording* · folder {md_code(self.folder)}")
            self.sessions = gui.add_dropdown("recording", (_NONE,), hint="the recordings folder")
            self.session_info = gui.add_markdown("")
            self.upload = gui.add_upload_button(
                "Upload .mcap", icon=viser.Icon.UPLOAD, mime_type=".mcap",
                hint=f"at most {binary_size(MAX_UPLOAD_BYTES)}",
            )  # fmt: skip
            self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
            self.pause = gui.add_button("Pause replay", icon=viser.Icon.PLAYER_PAUSE)
            self.speed = gui.add_dropdown("speed", tuple(SPEEDS), initial_value="1×")
            self.loop = gui.add_checkbox("loop", False, hint="at the end, play it again")
            self.seek = gui.add_slider("position (s)", 0.0, 1.0, 0.1, 0.0)
            self._seek_shown = 0.0  # the position the refresh last put on the slider
            self.position = gui.add_markdown("")
            self.reestimate = gui.add_checkbox(
                "re-estimate", False, hint="the estimator on the replayed samples, with the "
                "Estimator controls' parameters",
            )  # fmt: skip
            self.live = gui.add_button("Back to live", icon=viser.Icon.ANTENNA)
        #: the largest upload accepted (bytes)
        self.max_upload_bytes = MAX_UPLOAD_BYTES
        # refused as soon as a tab announces it, before its data come
        self.upload_guard = UploadGuard(
            dash.server,
            self.upload,
            lambda name, size: check_upload_size(name, size, self.max_upload_bytes),
        )
        self._connect()
        self.refresh(force=True)

    # ---------------------------------------------------------------- callbacks
    def _connect(self) -> None:
        @self.record.on_click
        def _(event: viser.GuiEvent) -> None:
            with self._lock:
                if self.recorder is not None and self.recorder.recording:
                    self._stop_recording()
                else:
                    self._start_recording(event)
            self.refresh(force=True)
            saved = getattr(self, "_select_next", None)
            if saved in self.sessions.options:  # the browser shows the recording just saved
                self.sessions.value = saved

        @self.upload.on_upload
        def _(event: viser.GuiEvent) -> None:
            up = take_upload(self.upload)  # (the button keeps no upload, refused or not)
            try:
                self._save_upload(event, up.name, up.content)
            finally:
                self.upload_guard.done(event, up.name)  # our notification replaces the tab's

        @self.sessions.on_update
        def _(event: viser.GuiEvent) -> None:
            self._show_info()

        @self.play.on_click
        def _(event: viser.GuiEvent) -> None:
            self.start_replay(event)

        @self.pause.on_click
        def _(event: viser.GuiEvent) -> None:
            if self.controller is not None:
                self.controller.pause()

        @self.speed.on_update
        def _(event: viser.GuiEvent) -> None:
            if self.controller is not None:
                self.controller.speed = SPEEDS.get(self.speed.value, 1.0)

        @self.loop.on_update
        def _(event: viser.GuiEvent) -> None:
            if self.controller is not None:
                self.controller.loop = bool(self.loop.value)

        @self.seek.on_update
        def _(event: viser.GuiEvent) -> None:
            if event.client is not None and self.controller is not None and self.loaded:
                self._seek_shown = target = self.seek.value
                self.controller.seek(float(target))

        @self.reestimate.on_update
        def _(event: viser.GuiEvent) -> None:
            self.update_reestimation(event)

        @self.live.on_click
        def _(event: viser.GuiEvent) -> None:
            if self.controller is not None:
                self.controller.pause()
            self.dash.set_source("live")

    def _save_upload(self, event: viser.GuiEvent, name: str, content: bytes) -> None:
        """Check an uploaded file and save it in the folder; tell the tab how it went."""
        try:
            path, problem = validate_upload(name, content, self.max_upload_bytes, self.folder)
        except ValueError as exc:
            self.dash._notify(event, "Upload refused", str(exc))
            return
        except OSError as exc:  # the folder cannot be written (missing, read-only, full)
            log.warning("upload %r not saved: %s", name, exc)
            self.dash._notify(event, "Upload failed", f"could not save it in {self.folder}: {exc}")
            return
        name = os.path.basename(path)
        self.refresh(force=True)
        if name in self.sessions.options:
            self.sessions.value = name
        if problem is not None:  # saved, but only part of it can be read
            log.warning("upload %s is damaged: %s", name, problem)
            if event.client is not None:
                event.client.add_notification(
                    "Recording uploaded, damaged", f"{name} is in {self.folder}: {problem}",
                    color="orange", auto_close_seconds=15.0,
                )  # fmt: skip
        elif event.client is not None:
            event.client.add_notification(
                "Recording uploaded", f"{name} is in {self.folder}", color="green",
                auto_close_seconds=5.0,
            )  # fmt: skip

    def _start_recording(self, event: viser.GuiEvent | None) -> None:
        rec = Recorder(self.dash.session, self.folder, on_error=self._on_record_error)
        try:
            rec.start()
        except RecorderError as exc:
            self.dash._notify(event, "Recording not started", str(exc))
            return
        self.recorder = rec
        self.record.label = "Stop recording"
        self.record.icon = viser.Icon.PLAYER_STOP

    def _stop_recording(self) -> None:
        rec = self.recorder
        if rec is None:
            return
        stats = rec.stop()
        self.record.label = "Record"
        self.record.icon = viser.Icon.PLAYER_RECORD
        name = os.path.basename(stats.path or "")
        self._select_next = name  # the browser shows the new recording once listed
        self._last_saved = (
            f"saved {md_code(name)} · {stats.duration_s:.1f} s · {human_bytes(stats.bytes)} · "
            f"{stats.messages:,} messages" + (f" · ⚠ {md_text(stats.error)}" if stats.error else "")
        )

    def _on_record_error(self, message: str) -> None:
        log.error("recording stopped: %s", message)

    # ---------------------------------------------------------------- replay
    def reestimate_params(self) -> EstimatorParams:
        """Parameters for re-estimation: the live estimator's (or defaults), changed as the
        Estimator controls say. Raises ValueError naming a bad field."""
        dash = self.dash
        base: dict[str, Any] = EstimatorParams().to_dict()
        st = dash.live_model.status_of(dash.selection().device or "").get("estimator")
        if st is not None and st.status.params:
            base.update({k: v for k, v in st.status.params.items() if k in base})
        for name in ("variant", *dash.gui.estimator, *dash.gui.estimator_log):
            base[name] = dash.config_value(name)
        return EstimatorParams(**base)

    def update_reestimation(self, event: viser.GuiEvent | None = None) -> None:
        """Apply the re-estimate checkbox and the Estimator controls to the replay."""
        if self.controller is None:
            return
        if not self.reestimate.value:
            self.controller.reestimate = None
            return
        try:
            params = self.reestimate_params()
        except ValueError as exc:
            self.dash._notify(event, "Re-estimation not changed", str(exc))
            return
        self.controller.reestimate = params

    @property
    def reestimating(self) -> bool:
        return self.controller is not None and bool(self.reestimate.value) and bool(self.loaded)

    def start_replay(self, event: viser.GuiEvent | None = None) -> bool:
        name = self.sessions.value
        if name == _NONE:
            self.dash._notify(event, "Nothing to replay", f"No recording in {self.folder} yet.")
            return False
        try:
            path = resolve_recording(name, self.folder)
            if self.controller is None:
                self.controller = ReplayController(self.dash.open_replay_session())
            if self.loaded != name:
                recording = self.controller.load(path)
                self.loaded = name
                # the charts' x is the recording's time, the position slider's (after a seek too)
                self.dash.reset_replay_view(recording.start_ns or None)
                self.seek.max = max(0.1, round(self.controller.duration_s, 1))
                self.seek.value = self._seek_shown = 0.0
                self.update_reestimation(event)
            self.controller.speed = SPEEDS.get(self.speed.value, 1.0)
            self.controller.loop = bool(self.loop.value)
            self.controller.play()
        except ValueError as exc:  # RecordingError included
            self.dash._notify(event, "Replay not started", str(exc))
            return False
        self.dash.set_source("replay")
        return True

    # ---------------------------------------------------------------- refresh
    def refresh(self, force: bool = False) -> None:
        """Update the readouts (about 4 times a second) and, every few s, the folder's list."""
        rec = self.recorder
        if rec is not None and rec.recording:
            st = rec.stats
            self.record_info.content = (
                f"● recording {md_code(os.path.basename(st.path or ''))} · {st.duration_s:.1f} s · "
                f"{human_bytes(st.bytes)} · {st.messages:,} messages"
                + (f" · {st.dropped} dropped" if st.dropped else "")
            )
        elif rec is not None and rec.error and self.record.label != "Record":
            with self._lock:  # (the Record button may be stopping it at the same time)
                if self.recorder is rec and self.record.label != "Record":
                    self._stop_recording()
        else:
            saved = self._last_saved or "*not recording*"
            self.record_info.content = f"{saved} · folder {md_code(self.folder)}"
        now = time.monotonic()
        if force:  # (a callback's: the list is wanted now)
            self._listed_at = now
            self._list()
        elif now - self._listed_at > LIST_EVERY_S and not self._listing():
            # off the refresh thread: a file without a summary is read whole to be listed
            self._listed_at = now
            self._lister = threading.Thread(target=self._list, name="vdamp-dash-list", daemon=True)
            self._lister.start()
        c = self.controller
        if c is not None and self.loaded:
            pos, dur = c.position_s, c.duration_s
            state = "playing" if c.playing else ("ended" if c.ended else "paused")
            if c.loop and c.passes > 1:
                state += f" · pass {c.passes}"
            err = f" · ⚠ {md_text(c.error)}" if c.error else ""
            self.position.content = (
                f"{md_code(self.loaded)} · {pos:.1f} / {dur:.1f} s · {state}{err}"
            )
            value = min(self.seek.max, round(pos, 1))
            # not while a tab's move of the slider is in flight (viser stores it before the
            # callback seeks): the old position put back then would be what the callback seeks to
            if self.seek.value == self._seek_shown and abs(self.seek.value - value) >= 0.1:
                self.seek.value = self._seek_shown = value  # from the program: no seek
        else:
            self.position.content = ""

    def _listing(self) -> bool:
        return self._lister is not None and self._lister.is_alive()

    def _list(self) -> None:
        with self._list_lock:
            self._list_locked()

    def _list_locked(self) -> None:
        try:
            infos = list_recordings(self.folder, self._list_cache)
        except OSError as exc:
            self.session_info.content = f"⚠ cannot read {md_code(self.folder)}: {exc.strerror}"
            return
        self._infos = {i.name: i for i in infos}
        names = tuple(self._infos) or (_NONE,)
        if tuple(self.sessions.options) != names:
            current = self.sessions.value
            self.sessions.options = names
            # the recording just saved; else keep the choice; else the newest (listed first)
            new = getattr(self, "_select_next", None)
            self.sessions.value = new if new in names else current if current in names else names[0]
            self._select_next = None
        self._show_info()

    def _show_info(self) -> None:
        info = self._infos.get(self.sessions.value)
        if info is None:
            self.session_info.content = "*no recording yet*"
            return
        start = info.start.strftime("%Y-%m-%d %H:%M:%S UTC") if info.start else "–"
        devices = md_text(", ".join(info.devices)) or "–"
        text = (
            f"{start} · {info.duration_s:.1f} s · {human_bytes(info.size)} · "
            f"{info.messages:,} messages · {devices}"
        )
        if self._being_recorded(info.path):  # (no summary yet: it is not damaged)
            text = f"● being recorded · {text}"
        elif info.problem:
            text += f"  \n⚠ {md_text(info.problem)}"
        self.session_info.content = text

    def _being_recorded(self, path: str) -> bool:
        """Whether Record is writing into ``path`` now (a file with no summary until it stops,
        which the listing takes for one whose recorder was killed)."""
        rec = self.recorder
        if rec is None or not rec.recording or not rec.stats.path:
            return False
        return os.path.abspath(rec.stats.path) == os.path.abspath(path)

    def close(self) -> None:
        if self._lister is not None:
            self._lister.join(timeout=10.0)
        with self._lock:
            if self.recorder is not None and self.recorder.recording:
                self._stop_recording()
        if self.controller is not None:
            self.controller.close()
            self.controller = None
