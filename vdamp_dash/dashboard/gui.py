"""The dashboard's page: every control and readout, built in one function.

:func:`build_gui` lays the page out and returns a :class:`Gui` of handles; it attaches no
behaviour (``app.Dashboard`` does, with ``@handle.on_update``). Everything is added to the
server-level ``server.gui``, so every open tab shows and changes the same state, and a tab
opened later (or reloaded) comes back to it.

Layout: the charts in a panel docked left, the 3D view in the middle, the controls in the main
panel on the right.
"""

from __future__ import annotations

import html
import math
import re
from dataclasses import dataclass, field

import viser

from estimator.params import BOUNDS, EstimatorParams
from vdamp_dash import wire
from vdamp_dash.dashboard import charts
from vdamp_dash.dashboard.web_flags import WINDOW_MAX_S, WINDOW_MIN_S, WINDOW_S

#: reference profile parameters: profile -> name -> (label, min, max, step, initial)
PROFILE_SLIDERS: dict[str, dict[str, tuple[str, float, float, float, float]]] = {
    "constant": {"value": ("D_d (N m s/rad)", 0.0, 10.0, 0.05, 3.0)},
    "eq31": {
        "a0": ("a0 (N m s/rad)", 0.0, 10.0, 0.05, wire.EQ31_DEFAULTS["a0"]),
        "a1": ("a1 (N m s/rad)", -5.0, 10.0, 0.05, wire.EQ31_DEFAULTS["a1"]),
        "f1": ("f1 (Hz)", 0.0, 1.0, 0.005, wire.EQ31_DEFAULTS["f1"]),
        "a2": ("a2 (N m s/rad)", -5.0, 10.0, 0.05, wire.EQ31_DEFAULTS["a2"]),
        "f2": ("f2 (Hz)", 0.0, 1.0, 0.005, wire.EQ31_DEFAULTS["f2"]),
    },
    "steps": {"period": ("period (s)", 0.5, 60.0, 0.5, 5.0)},
    "sine": {
        "mean": ("mean (N m s/rad)", 0.0, 10.0, 0.05, 3.0),
        "amplitude": ("amplitude (N m s/rad)", -5.0, 5.0, 0.05, 1.0),
        "frequency": ("frequency (Hz)", 0.0, 2.0, 0.01, 0.1),
    },
    "ramp": {
        "start": ("start (N m s/rad)", 0.0, 10.0, 0.05, 1.0),
        "end": ("end (N m s/rad)", 0.0, 10.0, 0.05, 5.0),
        "duration": ("duration (s)", 1.0, 120.0, 1.0, 30.0),
    },
}
PROFILE_HELP = {
    "constant": "D_d(t) = D_d",
    "eq31": "eq. 31: D_d(t) = a0 + a1 sin²(f1 π t) + a2 sin²(f2 π t)",
    "steps": "each value held for one period, cyclically",
    "sine": "D_d(t) = mean + amplitude sin(2π f t)",
    "ramp": "from start to end over duration, then held",
}
_B, _P0 = BOUNDS, EstimatorParams()  # (the sliders stay within the parameters' bounds)
#: estimator parameters on linear sliders: name -> (label, min, max, step, initial)
ESTIMATOR_SLIDERS: dict[str, tuple[str, float, float, float, float]] = {
    "order": ("order n", _B["order"][0], _B["order"][1], 1, _P0.order),
    "lambda_min": ("λ_min", 0.5, _B["lambda_min"][1], 0.001, _P0.lambda_min),
    "lambda_c": ("λ_c", 0.5, _B["lambda_c"][1], 0.001, _P0.lambda_c),
    "delta": ("δ", _B["delta"][0], _B["delta"][1], 0.00001, _P0.delta),
    # robust only: the dead zone, and the two terms of the damping band (estimator.rls)
    "v_hold": ("dead zone (rad/s)", _B["v_hold"][0], 0.5, 0.01, _P0.v_hold),
    "band_offset": ("band: model error ×", _B["band_offset"][0], 5.0, 0.1, _P0.band_offset),
    "band_floor": ("band: floor (of D)", _B["band_floor"][0], 0.1, 0.001, _P0.band_floor),
}
#: estimator parameters on log10 sliders: name -> (label, min exp, max exp, step, initial exp)
ESTIMATOR_LOG_SLIDERS: dict[str, tuple[str, float, float, float, float]] = {
    "rho": ("log10 ρ", -2.0, 6.0, 0.1, math.log10(_P0.rho)),
    "p0": ("log10 P(0)", -2.0, 6.0, 0.1, math.log10(_P0.p0)),
}
EXCITATION_KINDS = ("manual", "sine", "chirp")


@dataclass
class Gui:
    """Handles of everything on the page."""

    charts: dict[str, viser.GuiUplotHandle]
    chart_panel: viser.PanelHandle
    chart_tab: viser.GuiTabHandle
    banner: viser.GuiHtmlHandle
    # view
    device: viser.GuiDropdownHandle
    joint: viser.GuiDropdownHandle
    window: viser.GuiSliderHandle
    pause: viser.GuiButtonHandle
    readouts: viser.GuiMarkdownHandle
    # damping reference
    profile: viser.GuiDropdownHandle
    profile_help: viser.GuiMarkdownHandle
    profile_params: dict[str, dict[str, viser.GuiInputHandle]]
    steps_values: viser.GuiTextHandle
    only_joint: viser.GuiCheckboxHandle
    control: viser.GuiMarkdownHandle
    take_control: viser.GuiButtonHandle
    #: the simulator's damping controller: closed loop (vdamp/D/sim/controller)
    closed_loop: viser.GuiCheckboxHandle
    # simulator excitation
    excitation_folder: viser.GuiFolderHandle
    hold: viser.GuiCheckboxHandle
    excitation_kind: viser.GuiDropdownHandle
    amplitude: viser.GuiSliderHandle
    frequency: viser.GuiSliderHandle
    # estimator
    variant: viser.GuiDropdownHandle
    estimator: dict[str, viser.GuiSliderHandle]
    estimator_log: dict[str, viser.GuiSliderHandle]
    estimator_note: viser.GuiMarkdownHandle
    reset: viser.GuiButtonHandle
    # status
    status: viser.GuiMarkdownHandle
    # recording and replay (filled by app when the recorder is available)
    recording_folder: viser.GuiFolderHandle
    extra: dict[str, object] = field(default_factory=dict)


def panel_label(title: str, device: str | None, source: str) -> str:
    """The control panel's title: the program, the device shown (if any), live or replay."""
    shown = "replay" if source == "replay" else "live damping"
    return " · ".join(x for x in (title, device, shown) if x)


def build_gui(server: viser.ViserServer, title: str = "vdamp") -> Gui:
    """Lay out the page on ``server.gui`` (shared by every tab)."""
    gui = server.gui
    gui.configure_theme(
        control_width="medium",
        show_logo=False,
        show_share_button=False,
        brand_color=(242, 142, 43),
    )
    gui.set_panel_label(panel_label(title, None, "live"))
    gui.main_panel.dock_right()

    panel = gui.add_panel()
    with panel.add_tab("Live charts", viser.Icon.CHART_LINE) as chart_tab:
        chart_handles = charts.add_charts(gui)
    panel.dock_left()
    panel.set_width(600)

    banner = gui.add_html("", visible=False)
    with gui.add_folder("View"):
        device = gui.add_dropdown("device", ("—",), hint="devices heard on vdamp/**")
        joint = gui.add_dropdown("joint", ("0",), visible=False)
        window = gui.add_slider(
            "window (s)", WINDOW_MIN_S, WINDOW_MAX_S, 1.0, WINDOW_S, hint="time shown by the charts"
        )
        pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE, hint="data keep arriving")
        readouts = gui.add_markdown("*waiting for data…*")

    with gui.add_folder("Damping reference"):
        profile = gui.add_dropdown("profile", tuple(PROFILE_SLIDERS), initial_value="constant")
        profile_help = gui.add_markdown(PROFILE_HELP["constant"])
        profile_params: dict[str, dict[str, viser.GuiInputHandle]] = {}
        steps_values = gui.add_text(
            "values (N m s/rad)", "2, 4, 3", visible=False, hint="comma-separated dampings"
        )
        for name, params in PROFILE_SLIDERS.items():
            profile_params[name] = {}
            for key, (label, lo, hi, step, init) in params.items():
                profile_params[name][key] = gui.add_slider(
                    label, lo, hi, step, init, visible=name == "constant"
                )
        profile_params["steps"]["values"] = steps_values
        only_joint = gui.add_checkbox(
            "selected joint only", False, visible=False, hint="else every joint of the device"
        )
        control = gui.add_markdown("")
        take_control = gui.add_button(
            "Take control",
            icon=viser.Icon.HAND_STOP,
            color="red",
            visible=False,
            hint="another controller holds the device: take it over (asks first)",
        )
        closed_loop = gui.add_checkbox(
            "closed loop",
            False,
            visible=False,
            hint="the simulator's controller: eq. 25 with the friction parameters it identifies "
            "online (docs/control.md), else with its model as given",
        )

    with gui.add_folder("Simulator excitation") as excitation_folder:
        hold = gui.add_checkbox("hold the link still", False)
        excitation_kind = gui.add_dropdown("motion", EXCITATION_KINDS, initial_value="manual")
        amplitude = gui.add_slider("amplitude (rad)", 0.0, 1.5, 0.01, 0.6)
        frequency = gui.add_slider(
            "frequency (Hz)",
            0.05,
            5.0,
            0.05,
            2.0,
            hint="sine: its frequency; manual, chirp: the top",
        )
    excitation_folder.visible = False

    with gui.add_folder("Estimator"):
        variant = gui.add_dropdown("variant", wire.VARIANTS, initial_value="robust")
        estimator = {
            name: gui.add_slider(label, lo, hi, step, init)
            for name, (label, lo, hi, step, init) in ESTIMATOR_SLIDERS.items()
        }
        estimator_log = {
            name: gui.add_slider(label, lo, hi, step, init)
            for name, (label, lo, hi, step, init) in ESTIMATOR_LOG_SLIDERS.items()
        }
        estimator_note = gui.add_markdown("ρ = 1e+03 · P(0) = 1e+03 I")
        reset = gui.add_button("Reset estimator", icon=viser.Icon.REFRESH, color="orange")

    with gui.add_folder("Status"):
        status = gui.add_markdown("*no device yet*")

    with gui.add_folder("Recording and replay", expand_by_default=False) as recording_folder:
        pass

    return Gui(
        charts=chart_handles,
        chart_panel=panel,
        chart_tab=chart_tab,
        banner=banner,
        device=device,
        joint=joint,
        window=window,
        pause=pause,
        readouts=readouts,
        profile=profile,
        profile_help=profile_help,
        profile_params=profile_params,
        steps_values=steps_values,
        only_joint=only_joint,
        control=control,
        take_control=take_control,
        closed_loop=closed_loop,
        excitation_folder=excitation_folder,
        hold=hold,
        excitation_kind=excitation_kind,
        amplitude=amplitude,
        frequency=frequency,
        variant=variant,
        estimator=estimator,
        estimator_log=estimator_log,
        estimator_note=estimator_note,
        reset=reset,
        status=status,
        recording_folder=recording_folder,
    )


#: what markdown reads as markup inside a line (a line of ours never starts with the text)
_MD_PUNCT = re.compile(r"([\\`*_\[\]|~])")


def md_text(text: object) -> str:
    """``text`` from outside the program (a status from the wire, a recording's metadata or
    name) for viser's markdown, shown as itself: viser renders raw HTML in markdown unsanitised,
    scripts included, so anyone who can publish a status could otherwise run script in every
    tab. HTML's ``& < >`` become entities, markdown's punctuation is escaped (so ``|`` cannot
    split a table cell nor ``*`` start emphasis), line breaks become spaces.

    >>> print(md_text('<img src=x onerror="alert(1)"> | *a*'))
    &lt;img src=x onerror="alert(1)"&gt; \\| \\*a\\*
    """
    t = " ".join(html.escape(str(text), quote=False).splitlines())
    return _MD_PUNCT.sub(r"\\\1", t)


def md_code(text: object) -> str:
    """``text`` from outside the program as a markdown code span: shown verbatim (markdown
    renders no HTML in a code span); a backtick in it becomes ``'`` so it cannot end the span.

    >>> md_code("a`<b>.mcap")
    "`a'<b>.mcap`"
    """
    return "`" + " ".join(str(text).replace("`", "'").splitlines()) + "`"


def banner_html(level: str, text: str) -> str:
    """A coloured banner: ``level`` is "error", "warning" or "info"."""
    colors = {
        "error": ("#fdecea", "#b3261e"),
        "warning": ("#fff4e0", "#8a5300"),
        "info": ("#e8f1fb", "#1c4f82"),
    }
    bg, fg = colors.get(level, colors["info"])
    return (
        f'<div style="background:{bg};color:{fg};border-left:4px solid {fg};padding:8px 10px;'
        f'border-radius:4px;font-size:0.85em;line-height:1.35;margin:4px 0">{text}</div>'
    )
