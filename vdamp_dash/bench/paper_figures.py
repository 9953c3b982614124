"""PNG figures of ``vdamp bench paper``, laid out like the paper's Figs. 3-5 and 7-10."""

from __future__ import annotations

import os

import numpy as np

from vdamp_dash.figures import pyplot, save_png

plt = pyplot()


def _save(fig, out: str, name: str) -> None:
    save_png(fig, os.path.join(out, name))


def _rel_err(d, ref):
    with np.errstate(invalid="ignore", divide="ignore"):
        return 100.0 * (d - ref) / ref


def fig_torque_velocity(e: dict, out: str) -> None:
    r = e["sim"]
    v, tau = r.velocity[:, 0], r.torque[:, 0]
    step = max(1, len(v) // 20000)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    ax.plot(v[::step], tau[::step], ".", ms=1.5, alpha=0.4, label="measured")
    xs = np.linspace(v.min(), v.max(), 2)
    ax.plot(xs, e["trend_slope"] * xs, "r-", label=f"trend line D = {e['trend_slope']:.2f} Nms/rad")
    ax.set_xlabel("velocity [rad/s]")
    ax.set_ylabel("dissipation torque [Nm]")
    ax.set_title("Fig. 5: torque vs velocity, D_d = 3 Nms/rad")
    ax.legend()
    ax.grid(alpha=0.3)
    _save(fig, out, "fig5_torque_velocity.png")


def fig_torque(e: dict, out: str, name: str, title: str, with_force: bool) -> None:
    r = e["sim"]
    run = e["runs"][0]
    t, tau = r.t, r.torque[:, 0]
    span = tau.max() - tau.min()
    rows = 3 if with_force else 2
    fig, axes = plt.subplots(rows, 1, figsize=(9, 2.4 * rows), sharex=True)
    k = 0
    if with_force:
        axes[0].plot(t, r.normal_force[:, 0], lw=0.6)
        axes[0].set_ylabel("F_n [N]")
        k = 1
    axes[k].plot(t, tau, lw=0.6, label="measured")
    axes[k].plot(t, run.torque_est, "--", lw=0.6, label=f"estimated ({run.label})")
    axes[k].set_ylabel("torque [Nm]")
    axes[k].legend(loc="upper right", fontsize=8)
    axes[k + 1].plot(t, 100 * (tau - run.torque_est) / span, lw=0.5)
    axes[k + 1].set_ylabel("normalised error [%]")
    axes[k + 1].set_xlabel("time [s]")
    axes[0].set_title(title)
    for ax in axes:
        ax.grid(alpha=0.3)
    _save(fig, out, name)


def fig_damping(e: dict, out: str, name: str, title: str) -> None:
    r = e["sim"]
    t, ref = r.t, r.damping_ref[:, 0]
    robust, paper = e["runs"][0], e["runs"][1]
    ok = ~r.saturated[:, 0]
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    axes[0].plot(t, robust.weights[:, 0], "-", lw=0.7, label="w1")
    axes[0].plot(t, robust.weights[:, 1], "--", lw=0.7, label="w2")
    axes[0].set_ylabel("coefficients")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(t, ref, "k-", lw=1.0, label="reference")
    axes[1].plot(t, robust.damping, lw=0.6, label="estimated (robust)")
    axes[1].plot(t, paper.damping, lw=0.4, alpha=0.6, label="estimated (paper)")
    hi = np.nanmax(ref) * 1.6
    axes[1].set_ylim(0, hi)
    axes[1].set_ylabel("damping [Nms/rad]")
    axes[1].legend(loc="upper right", fontsize=8)
    err = np.where(ok, _rel_err(robust.damping, ref), np.nan)
    axes[2].plot(t, err, lw=0.5)
    axes[2].set_ylim(-40, 40)
    axes[2].set_ylabel("error [%] (producible)")
    axes[2].set_xlabel("time [s]")
    axes[0].set_title(title)
    for ax in axes:
        ax.grid(alpha=0.3)
    _save(fig, out, name)


def fig_baselines(e: dict, out: str, name: str) -> None:
    r = e["sim"]
    t, ref = r.t, r.damping_ref[:, 0]
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.plot(t, ref, "k-", lw=1.2, label="reference")
    for run in e["runs"]:
        ax.plot(t, run.damping, lw=0.5, alpha=0.8, label=run.label)
    ax.set_ylim(0, np.nanmax(ref) * 2)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("damping [Nms/rad]")
    ax.set_title(f"{e['name']}: the estimators on identical data")
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    _save(fig, out, name)


def fig_friction(fr: dict, out: str) -> None:
    fit = fr["fit"]
    v, f, tau = fr["velocity"], fr["force"], fr["torque"]
    model = fit.torque(v, f)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    t = np.arange(len(tau)) / 1000.0
    ax.plot(t, tau, lw=0.5, label="measured")
    ax.plot(t, model, "--", lw=0.5, label="model (eq. 23, identified)")
    ax.set_xlabel("time [s] (runs at 0, 55, 135, 230 N)")
    ax.set_ylabel("torque [Nm]")
    ax.set_title("Fig. 3: measured and modelled dissipation torque")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    _save(fig, out, "fig3_friction_model.png")
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for level in fr["forces"]:
        sel = np.abs(f - level) < 2.5
        span = np.ptp(tau[sel])
        ax.plot(
            v[sel][::5],
            100 * (tau[sel] - model[sel])[::5] / span,
            ".",
            ms=1.5,
            label=f"{level:.0f} N",
        )
    ax.set_xlabel("velocity [rad/s]")
    ax.set_ylabel("normalised error [%]")
    ax.set_title("Fig. 4: model error vs velocity")
    ax.legend(fontsize=8, markerscale=5)
    ax.grid(alpha=0.3)
    _save(fig, out, "fig4_friction_error.png")


def write_all(exps: list[dict], fr: dict, out: str) -> None:
    const, eq31 = exps
    fig_torque_velocity(const, out)
    fig_torque(
        const,
        out,
        "fig7_constant_torque.png",
        "Fig. 7: measured and estimated torque, D_d = 3",
        False,
    )
    fig_damping(
        const,
        out,
        "fig8_constant_damping.png",
        "Fig. 8: coefficients, reference and estimated damping, D_d = 3",
    )
    fig_torque(
        eq31,
        out,
        "fig9_timevariant_torque.png",
        "Fig. 9: normal force, torque and error, eq. 31",
        True,
    )
    fig_damping(
        eq31,
        out,
        "fig10_timevariant_damping.png",
        "Fig. 10: coefficients, reference and estimated damping, eq. 31",
    )
    fig_baselines(eq31, out, "baselines_eq31.png")
    fig_baselines(const, out, "baselines_constant.png")
    fig_friction(fr, out)
