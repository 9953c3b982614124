"""The live uPlot charts: their series, scales and bands, and the data tuples for a window.

All charts share the cursor sync key :data:`SYNC_KEY`, so hovering one shows the same instant
on every other; the x axis is seconds since the device's first sample (``time: false``), the
same on every chart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import viser
import viser.uplot as up

from vdamp_dash.dashboard.model import Window
from vdamp_dash.dashboard.web_flags import WINDOW_S

SYNC_KEY = "vdamp"
#: chart height, px
HEIGHT = 136

#: colours (Tableau 10): measured, estimated, reference, band
MEASURED = "#4e79a7"
ESTIMATED = "#f28e2b"
REFERENCE = "#2b2b2b"
BAND = "rgba(242, 142, 43, 0.22)"
COEFFICIENTS = (
    "#4e79a7",
    "#f28e2b",
    "#59a14f",
    "#e15759",
    "#76b7b2",
    "#b07aa1",
    "#9c755f",
    "#edc948",
)


def _series(label: str, stroke: str, width: float = 1.5, **extra) -> up.Series:
    return up.Series(label=label, stroke=stroke, width=width, points={"show": False}, **extra)


_X = up.Series(label="t − newest (s)")


def scales(window_s: float) -> dict[str, up.Scale]:
    """The charts' scales for a window of ``window_s`` seconds: x fixed at ``[-window_s, 0]``.

    The x values are seconds before the window's newest sample (:func:`chart_data`), so the
    data slide through a fixed x axis, like an oscilloscope's. viser's uPlot component takes an
    x ``range`` given as numbers as the chart's bounds (it pins them when the chart is made and
    keeps a user's zoom across data; a double click goes back to them) and then leaves the x
    scale alone. With an automatic x scale (as the charts had until session 16) it kept the x
    range *relative* to the data's span from update to update, and a chart whose data changed
    between its making and its first drawing took the range not yet drawn as 0 to 1: that
    chart showed an empty slice for good (in 1 of about 8 suite runs on a loaded machine, a
    tab opened on a running demo, with the charts' hold after a connect of 2.5 s).
    """
    return {"x": up.Scale(time=False, range=(-float(window_s), 0.0))}


_CURSOR = up.Cursor(
    sync=up.Cursor_Sync(key=SYNC_KEY, setSeries=False), drag={"x": True, "y": False}
)
# the same y-axis width on every chart keeps their x axes aligned (the cursor sync shows it)
_AXES = (up.Axis(ticks={"show": False}), up.Axis(size=52, space=18, ticks={"show": False}))


@dataclass
class ChartSpec:
    """One chart: its title and series (after the x series)."""

    key: str
    title: str
    series: tuple[up.Series, ...]
    bands: tuple[up.Band, ...] | None = None


def coefficient_series(order: int) -> tuple[up.Series, ...]:
    return tuple(
        _series(f"w{i + 1}", COEFFICIENTS[i % len(COEFFICIENTS)]) for i in range(max(1, order))
    )


DAMPING_SERIES = (
    _series("reference", REFERENCE, 1.5, dash=(6, 4)),
    _series("estimate", ESTIMATED, 1.8),
    # the band does not set the y range: at low speed sigma is large and would squash the rest
    _series("−σ", "rgba(242, 142, 43, 0.35)", 0.5, auto=False),
    _series("+σ", "rgba(242, 142, 43, 0.35)", 0.5, auto=False),
)
#: drawn beside the recorded estimate while a replay re-estimates
REESTIMATE = _series("re-estimate", "#59a14f", 1.6)


#: where the rig cannot render the reference: its normal force at 0 (eq. 27: the passive Coulomb
#: friction exceeds the desired torque) or at F_max. Drawn as points at the damping the rig
#: renders there by the controller's model, the slope of eq. 23 at a fixed force,
#: ``C_p + C_a F_n`` (:func:`saturation_columns`), instead of leaving the gap unexplained; the
#: legend says that the reference is out of the rig's reach there
SATURATION_SERIES = (
    up.Series(label="F_n at 0: rig cannot render the reference (eq. 27), renders C_p",
              stroke="#9c755f", width=0, points={"show": True, "size": 5, "fill": "#9c755f"}),
    up.Series(label="F_n at F_max: rig cannot render the reference, renders C_p + C_a F_max",
              stroke="#e15759", width=0, points={"show": True, "size": 5, "fill": "#e15759"}),
)  # fmt: skip
#: the damping the controller aims to render with the force it commands (:func:`aim_column`):
#: the reference where its force is free, what its model renders at the clamp where it is not
AIM = _series("controller's aim (its model)", "#76b7b2", 1.4)
#: the force within this fraction of F_max of 0 or of F_max counts as saturated
SATURATION_MARGIN = 0.005
#: the simulator's F_max and eq. 23's viscous terms (Table I), when no status says otherwise
F_MAX_DEFAULT = 250.0
C_P_DEFAULT = 0.0969
C_A_DEFAULT = 0.003253


def damping_series(reestimate: bool) -> tuple[up.Series, ...]:
    """The damping chart's series (after x): the reference, the estimate and its band, the
    controller's aim (:data:`AIM`), the re-estimate or not, then the saturation markers
    (:data:`SATURATION_SERIES`)."""
    base = (*DAMPING_SERIES, AIM, REESTIMATE) if reestimate else (*DAMPING_SERIES, AIM)
    return (*base, *SATURATION_SERIES)


SPECS: tuple[ChartSpec, ...] = (
    ChartSpec(
        "torque",
        "Torque (N m): measured vs estimated",
        (_series("measured", MEASURED, 1.2), _series("estimated", ESTIMATED, 1.5)),
    ),
    ChartSpec(
        "damping",
        "Damping (N m s/rad): estimate ± σ vs reference and the controller's aim",
        damping_series(False),
        # series indices counting x as 0: the band fills between +σ (4) and −σ (3)
        (up.Band(series=(4, 3), fill=BAND),),
    ),
    ChartSpec("velocity", "Velocity (rad/s)", (_series("measured", MEASURED),)),
    ChartSpec("force", "Normal force (N)", (_series("F_n", "#59a14f"),)),
    ChartSpec("forgetting", "Forgetting factor λ", (_series("λ", "#b07aa1"),)),
    ChartSpec("weights", "Polynomial coefficients w", coefficient_series(2)),
)


def add_chart(
    gui: viser.GuiApi,
    spec: ChartSpec,
    series: tuple[up.Series, ...] | None = None,
    order: float | None = None,
    data: tuple[np.ndarray, ...] | None = None,
    window_s: float = WINDOW_S,
) -> viser.GuiUplotHandle:
    """Add one chart (empty, or with ``data``) for a window of ``window_s`` seconds (its x
    axis, :func:`scales`) in the current GUI container.

    A chart's series are fixed for its life: viser's uPlot does not survive a change of
    ``series`` (it draws nothing afterwards), so a chart whose series change is replaced by a
    new one at the same ``order`` (see ``Dashboard``).
    """
    series = spec.series if series is None else series
    return gui.add_uplot(
        data=_empty(len(series)) if data is None else data,
        series=(_X, *series),
        bands=spec.bands,
        scales=scales(window_s),
        axes=_AXES,
        cursor=_CURSOR,
        legend=up.Legend(show=True, live=True),
        title=spec.title,
        height=HEIGHT,
        order=order,
    )


def add_charts(gui: viser.GuiApi, window_s: float = WINDOW_S) -> dict[str, viser.GuiUplotHandle]:
    """Add the charts (empty) in the current GUI container; returns them by key."""
    return {spec.key: add_chart(gui, spec, window_s=window_s) for spec in SPECS}


SPEC_OF = {spec.key: spec for spec in SPECS}


#: the charts' data go to the page as float32 (:func:`set_data`): 4 bytes a value, not 8. The
#: page shows 3-4 significant digits (the cursor's legend 3 decimals) and float32 keeps 7; an x
#: value (seconds before the newest point, at most the 60 s of the longest window) is kept to
#: 4 us, against 1 ms between samples at 1 kHz. Every refresh sends six charts' whole windows:
#: float32 halves what a tab receives (``vdamp bench dash`` prints it)
WIRE_DTYPE = np.float32

#: magnitudes uPlot can range and float32 holds: a chart whose values are all below about
#: 1e-307 (subnormal doubles such as 5e-324) gets a NaN y range and draws nothing (its padding
#: step, a power of ten below the data, underflows to 0); one with values above about 1e307 an
#: infinite one; float32 turns magnitudes above 3.4e38 into inf and below 1.4e-45 into 0
TINY, HUGE = 1e-30, 1e30


def plottable(y: np.ndarray) -> np.ndarray:
    """``y`` as uPlot can range it: ``|v| < TINY`` as 0, beyond ``±HUGE`` as ``±HUGE`` and
    ``±inf`` as NaN (a gap). A copy when anything changes, else ``y`` itself."""
    a = np.abs(y)
    tiny = (a < TINY) & (y != 0)  # (NaN compares false)
    huge = a > HUGE
    if tiny.any() or huge.any():
        y = y.copy()
        y[tiny] = 0.0
        y[np.isinf(y)] = np.nan
        np.clip(y, -HUGE, HUGE, out=y)
    return y


def _keep_scale(y: np.ndarray) -> np.ndarray:
    """The columns (series) of one chart's ``y``, each given a finite value at its first point.

    uPlot loses a chart's whole y scale (NaN: nothing drawn) when a series' first point has no
    finite value (measured in Chromium; one in the middle or at the end does no harm). On one
    x with the samples (:func:`merge_on_one_x`), a series that starts after the window's first
    point has none there: the estimate when the estimator started later (or its window
    starts a few points after the samples'), the measured torque when the estimates start
    first, and every point of the estimate without an estimator. Such a series takes its own
    first value there, so it is drawn from the window's start at that value (a short flat
    start), and a series with no value at all the value another series has there (one point
    draws no line: it stays absent from the picture). A copy when anything changes, else
    ``y`` itself.
    """
    head = np.isfinite(y[0])
    if head.all():
        return y
    y = y.copy()
    finite = np.isfinite(y)
    has = finite.any(axis=0)
    late = np.flatnonzero(~head & has)
    y[0, late] = y[finite[:, late].argmax(axis=0), late]
    if not has.all():
        given = y[0, has]
        y[0, ~has] = given[0] if given.size else 0.0
    return y


def _empty(series: int) -> tuple[np.ndarray, ...]:
    """A chart's data when there is nothing to draw: two points, at x = -1 and 0, of y = 0
    (uPlot needs two points; on the fixed x axis of :func:`scales`, a flat line at its end)."""
    return (np.array([-1.0, 0.0]),) + tuple(np.zeros(2) for _ in range(series))


def _data(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(x, *columns of y)`` for uPlot (at least two points)."""
    if x.shape[0] < 2:  # uPlot needs two points: show a flat nothing
        return _empty(y.shape[1])
    y = _keep_scale(plottable(y))  # (whole chart at once: a few numpy calls, not per series)
    return (x, *(np.ascontiguousarray(y[:, i]) for i in range(y.shape[1])))


def merge_on_one_x(groups: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Series of groups with abscissae of their own, on one x (uPlot's data share one x).

    Parameters
    ----------
    groups : list of (t, y)
        ``t`` of shape ``(n,)``, non-decreasing; ``y`` of shape ``(n, k)``.

    Returns
    -------
    x : ndarray
        Every group's abscissae, in time order (an earlier group's first at equal times).
    y : ndarray, shape (len(x), sum of k)
        The groups' columns side by side. At every point a series has the value of its last
        point at or before it (its own values at its own points; sample and hold between them:
        drawn, it is the same line); NaN before its first point and after its last, so a series
        that stopped (an estimator that stopped) ends where its data end, on a chart that goes
        on.
    """
    x = np.concatenate([t for t, _ in groups])
    x = x[np.argsort(x, kind="stable")]
    cols = []
    for t, y in groups:
        if t.shape[0] == 0:
            cols.append(np.full((x.shape[0], y.shape[1]), np.nan))
            continue
        last = np.searchsorted(t, x, side="right") - 1  # its last row at or before each point
        held = y[last]
        held[(last < 0) | (x > t[-1])] = np.nan
        cols.append(held)
    return x, np.concatenate(cols, axis=1)


def set_data(handle: viser.GuiUplotHandle, arrays: tuple[np.ndarray, ...]) -> None:
    """``handle.data = arrays`` as :data:`WIRE_DTYPE`, without viser's type cast.

    viser (1.x) casts an assigned uPlot ``data`` to its type hint, float64, by comparing that
    hint with ``npt.NDArray[np.float16]``, ``[np.float32]`` and ``[np.float64]``, for the tuple
    and for each array; each such subscription of a typing alias costs about 20 us on Python
    3.11 (on the build VM), so the six charts' 17 arrays cost 2.5 ms per refresh: 5-6 % of a
    core at 20 refreshes a second. This does what the setter does after its cast, in float32:
    each array as a copy (so the message queued for the page aliases nothing that changes
    later), stored on the handle and queued as an update. viser sends an array with its dtype
    and the page reads it as a typed array of that dtype (a ``Float32Array``), which uPlot
    takes as it takes a ``Float64Array``. A handle without the internals this relies on
    (another viser version), or a removed one, goes through the setter (float64).
    """
    impl = getattr(handle, "_impl", None)
    queue = getattr(handle, "_queue_update", None)
    props = getattr(impl, "props", None)
    if queue is None or not hasattr(props, "data") or getattr(impl, "removed", True):
        handle.data = arrays
        return
    data = tuple(np.array(a, dtype=WIRE_DTYPE) for a in arrays)
    props.data = data
    queue("data", data)


def saturation_columns(
    s_y: np.ndarray, f_max: float, c_p: float = C_P_DEFAULT, c_a: float = C_A_DEFAULT
) -> np.ndarray:
    """The saturation markers' columns from the samples' columns, shape ``(n, 2)``: where the
    normal force is within :data:`SATURATION_MARGIN` of 0 (first column) or of ``f_max``
    (second), the damping eq. 23 renders at that fixed force, ``c_p + c_a F_n`` (its slope:
    the Coulomb terms are flat away from rest); NaN elsewhere."""
    force = s_y[:, 2]
    margin = SATURATION_MARGIN * f_max
    rendered = c_p + c_a * force
    with np.errstate(invalid="ignore"):
        low = np.where(force <= margin, rendered, np.nan)
        high = np.where(force >= f_max - margin, rendered, np.nan)
    return np.stack([low, high], axis=1)


def aim_column(
    s_y: np.ndarray, f_max: float, c_p: float = C_P_DEFAULT, c_a: float = C_A_DEFAULT
) -> np.ndarray:
    r"""The damping the controller aims to render, from the samples' columns, shape ``(n,)``.

    It is what the controller's own model says the rig renders with the force it commands:
    the slope (eq. 1, what the estimator estimates) of its model's torque, eq. 23 with the
    parameters its law uses, along that force. Where the force is free, eq. 25 makes that
    model's torque equal :math:`D_d \dot\phi` (eqs. 23-25), so the aim is the reference,
    whatever the parameters; where the force is clamped (:func:`saturation_columns`, the same
    test and value) it is the slope at the clamped force,

    .. math::

        D_{aim} = \begin{cases} \hat C_p + \hat C_a F_n & F_n \text{ at } 0
        \text{ (eq. 27) or at } F_{max} \\ D_d & \text{otherwise.} \end{cases}

    ``c_p, c_a``: the law's :math:`\hat C_p, \hat C_a`, the identified ones in closed loop,
    the nominal ones of eq. 25 in open loop (the simulator's status, ``app._controller_model_of``).
    A gap between the estimate and this line is the controller's model error (what the closed
    loop corrects); between this line and the reference, what the rig cannot render. NaN where
    the force is not finite. The test uses the measured force (the one on the plates, a
    sample's ``normal_force``), not eq. 25 recomputed: a decimated window's row pairs each
    column's extremes of a bucket, and the force's minimum and maximum are kept by it."""
    sat = saturation_columns(s_y, f_max, c_p, c_a)
    aim = np.where(np.isfinite(s_y[:, 2]), s_y[:, 4], np.nan)
    aim = np.where(np.isfinite(sat[:, 1]), sat[:, 1], aim)
    return np.where(np.isfinite(sat[:, 0]), sat[:, 0], aim)


def chart_data(
    win: Window,
    reestimate: bool = False,
    f_max: float = F_MAX_DEFAULT,
    viscous: tuple[float, float] = (C_P_DEFAULT, C_A_DEFAULT),
) -> dict[str, tuple[np.ndarray, ...]]:
    """The data tuple of every chart for ``win`` (x first, in seconds before ``win.t_end``: the
    x axis of :func:`scales`); ``reestimate``: with the re-estimate.

    The torque and damping charts draw the sample's own series (the measured torque, the
    reference) and the estimate's on one x (:func:`merge_on_one_x`), so without an estimator,
    or after it stopped, they still show the samples. Every chart's x spans the samples' window
    (the forgetting factor and the coefficients, estimates only, get the window's first and
    last sample times as points with no value), so every chart's data span the same times. The
    damping chart has the controller's aim (:func:`aim_column`) after the estimate's band and
    ends with the saturation markers (:func:`saturation_columns`; ``f_max``: the device's
    largest normal force, ``viscous``: its controller's law's ``C_p, C_a``).
    """
    # x: seconds before the window's newest sample, on the fixed axis of :func:`scales`
    t_end = win.t_end if math.isfinite(win.t_end) else 0.0
    s_t, e_t, w_t = win.s_t - t_end, win.e_t - t_end, win.w_t - t_end
    s_y, e_y = win.s_y, win.e_y
    ends = s_t[[0, -1]] if s_t.shape[0] else s_t

    def estimates_only(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        # merge_on_one_x with the two ends, cheaply: a point with no value before and after
        if not ends.shape[0]:
            return _data(t, y)
        before = int(not t.shape[0] or ends[0] < t[0])
        after = int(ends[-1] > (t[-1] if t.shape[0] else ends[0]))
        gap = np.full((1, y.shape[1]), np.nan)
        x = np.concatenate([ends[:1]] * before + [t] + [ends[1:]] * after)
        return _data(x, np.concatenate([gap] * before + [y] + [gap] * after))

    damping = [3, 4, 5, 7] if reestimate else [3, 4, 5]
    # the reference, the aim and the saturation markers share the samples' x: reference,
    # estimate, band, aim, (re-estimate), markers
    own = np.concatenate(
        [s_y[:, [4]], aim_column(s_y, f_max, *viscous)[:, None],
         saturation_columns(s_y, f_max, *viscous)], axis=1,
    )  # fmt: skip
    d_x, d_y = merge_on_one_x([(s_t, own), (e_t, e_y[:, damping])])
    order = [0, 4, 5, 6, 1, *range(7, d_y.shape[1]), 2, 3]
    return {
        "torque": _data(*merge_on_one_x([(s_t, s_y[:, [3]]), (e_t, e_y[:, [1]])])),
        "damping": _data(d_x, d_y[:, order]),
        "velocity": _data(s_t, s_y[:, [1]]),
        "force": _data(s_t, s_y[:, [2]]),
        "forgetting": estimates_only(e_t, e_y[:, [6]]),
        "weights": estimates_only(w_t, win.w_y),
    }
