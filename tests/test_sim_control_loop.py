"""The closed-loop damping controller (issue 22) against an analytic rig, and in the simulator."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from sim import friction
from sim.control import ControllerParams, DampingController, rendered_damping_of

TRUE = np.array([friction.C_P, friction.C_A, friction.MU_P, friction.MU_A])
ERR = np.array([0.2, -0.15, -0.25, 0.3])


def analytic_run(controller: DampingController, theta: np.ndarray, seconds: float, joints=1):
    """Eq. 23 with ``theta`` exactly (no noise, lag or filter) driven by a hand whose speed
    sweeps 0.3-1.8 rad/s both ways, under a slowly varying reference; the controller's command
    of each tick applies at the next. Returns the commands, shape (T, J)."""
    rate = controller.params.rate
    t = np.arange(round(seconds * rate)) / rate
    v = 1.2 * np.sin(2 * np.pi * 0.5 * t) * (1 + 0.5 * np.sin(2 * np.pi * 0.07 * t))
    d = 2.5 + 1.0 * np.sin(2 * np.pi * 0.05 * t)
    cmd, out = np.zeros(joints), np.empty((t.size, joints))
    for k in range(t.size):
        vk = np.full(joints, v[k])
        tau = friction.eq23_torque(vk, cmd, *theta)
        out[k] = cmd
        cmd = controller.update(d[k], vk, tau, cmd)
    return out


def nominal(theta, **kw):
    kw.setdefault("delay", 0.0)  # the analytic rig measures the true velocity
    return ControllerParams(*theta, **kw)


def test_closed_loop_with_exact_parameters_is_open_loop_on_an_exact_rig():
    closed = DampingController(nominal(TRUE, closed_loop=True))
    open_ = DampingController(nominal(TRUE))
    a = analytic_run(closed, TRUE, 8.0)
    b = analytic_run(open_, TRUE, 8.0)
    assert closed.status == ["closed loop"]
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(closed.identified[0], TRUE, rtol=1e-9)


def test_the_law_converges_to_the_true_parameters_from_known_offsets():
    c = DampingController(nominal(TRUE * (1 + ERR), closed_loop=True), joints=2)
    analytic_run(c, TRUE, 20.0, joints=2)
    assert c.status == ["closed loop"] * 2
    np.testing.assert_allclose(c.identified, np.broadcast_to(TRUE, (2, 4)), rtol=5e-3)
    np.testing.assert_allclose(c.law_params, c.identified)
    # the law is eq. 25 with the true parameters: on the rig it renders the reference
    v = np.array([0.5, 1.0])
    f = c.law(3.0, v)
    np.testing.assert_allclose(friction.eq23_torque(v, f, *TRUE), 3.0 * v, rtol=1e-2)
    # the same controller open loop is eq. 25 with the parameters given, clamped
    c.with_loop(False)
    expect = friction.desired_force(3.0, v, *(TRUE * (1 + ERR)))
    np.testing.assert_array_equal(c.law(3.0, v), np.clip(expect, 0, c.params.F_max))
    assert c.status == ["open loop"] * 2


def test_before_warmup_it_falls_back_to_open_loop_and_says_so():
    c = DampingController(nominal(TRUE * (1 + ERR), closed_loop=True, warmup=5.0))
    analytic_run(c, TRUE, 2.0)
    assert c.status[0].startswith("fall-back to open loop: learning")
    np.testing.assert_array_equal(c.law_params[0], TRUE * (1 + ERR))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_parameters_on_a_noisy_rig_fall_back_as_the_fit_predicts_no_better(seed):
    """Eq. 23 exactly plus white torque noise (the controller's ``noise``): a fit of the noise
    predicts the next torque worse than the exact nominal model does (its a-priori error adds the
    estimate's own scatter), so the trust test keeps the law open loop, and the closed loop's
    commands are the open loop's wherever its status says so."""
    rng = np.random.default_rng(seed)
    closed = DampingController(nominal(TRUE, closed_loop=True))
    open_ = DampingController(nominal(TRUE))
    rate = closed.params.rate
    t = np.arange(round(6.0 * rate)) / rate
    v = 1.2 * np.sin(2 * np.pi * 0.5 * t) * (1 + 0.5 * np.sin(2 * np.pi * 0.07 * t))
    d = 2.5 + 1.0 * np.sin(2 * np.pi * 0.05 * t)
    cmd = np.zeros(1)
    fell_back = same = 0
    for k in range(t.size):
        vk = v[k : k + 1]
        tau = friction.eq23_torque(vk, cmd, *TRUE) + closed.params.noise * rng.standard_normal(1)
        new = closed.update(d[k], vk, tau, cmd)
        expect = open_.update(d[k], vk, tau, cmd)
        if t[k] >= 1.0 and closed.status[0] == (
            "fall-back to open loop: identified model predicts worse than the nominal"
        ):
            fell_back += 1
            same += bool(np.array_equal(new, expect))
        cmd = new
    assert fell_back >= 0.9 * np.sum(t >= 1.0)
    assert same == fell_back
    np.testing.assert_array_equal(closed.law_params[0], TRUE)


def test_parameters_beyond_the_bound_fall_back_to_open_loop():
    """The plant's mu_a is twice the model's: the identified deviation (+100 %) is beyond the
    trust bound (60 %), so the law stays open loop, finite, and the status names mu_a."""
    model = TRUE.copy()
    plant = TRUE * np.array([1.0, 1.0, 1.0, 2.0])
    c = DampingController(nominal(model, closed_loop=True, prior=5.0))
    cmds = analytic_run(c, plant, 10.0)
    assert np.all(np.isfinite(cmds)) and cmds.min() >= 0 and cmds.max() <= c.params.F_max
    assert "mu_a" in c.status[0] and c.status[0].startswith("fall-back to open loop")
    np.testing.assert_array_equal(c.law_params[0], model)
    assert c.deviation[0, 3] > c.params.bound  # it did learn, it does not use it


def test_holds_saturation_and_reversals_hold_the_learning_still():
    c = DampingController(nominal(TRUE * (1 + ERR), closed_loop=True), joints=1)
    analytic_run(c, TRUE, 3.0)
    before = c.get_state()
    cases = [
        (0.0, 0.0, 100.0),  # held still
        (1e-4, 0.5, 100.0),  # creeping
        (1.0, 5.0, c.params.F_max),  # saturated at F_max
        (1.0, 0.8, 0.0),  # saturated at 0
    ]
    for v, tau, f in cases:
        for _ in range(300):
            assert not c.learn([v], [tau], [f])[0]
    for k in ("A", "b", "x", "count", "e2", "e2_nom"):
        np.testing.assert_array_equal(c.get_state()[k], before[k], err_msg=k)
    # a reversal: the velocity now and delay ago of opposite sign is not learned from
    r = DampingController(nominal(TRUE, closed_loop=True, delay=0.005))
    tau1 = float(friction.eq23_torque(1.0, 100.0, *TRUE))
    used = [r.learn([s * 1.0], [s * tau1], [100.0])[0] for s in [1] * 10 + [-1] * 10]
    assert used[:5] == [False] * 5  # the pair's older half is not there yet
    assert used[5:10] == [True] * 5 and used[10:15] == [False] * 5 and used[15:] == [True] * 5


def test_a_spike_is_rejected_and_a_changed_plant_restarts_the_learning():
    c = DampingController(nominal(TRUE, closed_loop=True))
    analytic_run(c, TRUE, 2.0)
    v, f = np.array([1.0]), np.array([100.0])
    tau = friction.eq23_torque(v, f, *TRUE)
    assert not c.learn(v, tau + 5.0, f)[0]  # a 5 Nm spike
    assert c.learn(v, tau, f)[0]
    memory = round(c.params.memory * c.params.rate)
    for _ in range(memory + 1):  # the plant changed: every sample far off the model
        c.learn(v, tau + 5.0, f)
    assert c.status[0].startswith("fall-back to open loop: learning")
    assert c.get_state()["count"][0] == 0


@pytest.mark.parametrize(
    "junk", [np.nan, np.inf, -np.inf, 1e308, -1e308, 5e-324, 0.0, -0.0, 1e-300]
)
def test_junk_input_never_gives_a_non_finite_command(junk):
    c = DampingController(nominal(TRUE * (1 + ERR), closed_loop=True), joints=3)
    analytic_run(c, TRUE, 1.0, joints=3)
    prev = c.update(3.0, [1.0, 1.0, 1.0], [3.0, 3.0, 3.0], [100.0, 100.0, 100.0])
    for args in [
        (junk, [1.0, -1.0, 0.5], [3.0, -3.0, 1.5], [100.0] * 3),
        (3.0, [junk] * 3, [3.0] * 3, [100.0] * 3),
        (3.0, [1.0] * 3, [junk] * 3, [100.0] * 3),
        (3.0, [1.0] * 3, [3.0] * 3, [junk] * 3),
        ([junk, 3.0, -junk], [junk, -junk, 1.0], [junk] * 3, [-junk] * 3),
    ]:
        for _ in range(50):
            cmd = c.update(*args)
            assert np.all(np.isfinite(cmd)), (args, cmd)
            assert np.all((cmd >= 0) & (cmd <= c.params.F_max)), (args, cmd)
        assert np.all(np.isfinite(c.law_params))
    assert prev.shape == (3,)
    law = c.law(np.array([np.nan, np.inf, 3.0]), np.array([1.0, 1.0, np.nan]))
    np.testing.assert_array_equal(law, [0.0, 0.0, 0.0])  # the documented release


def test_controller_params_name_what_is_wrong():
    for kw, msg in [
        ({"closed_loop": 1}, "closed_loop: must be True or False"),
        ({"memory": 0.0}, "memory: must be > 0"),
        ({"memory": 1e-4}, "memory: must be at least 2 samples"),
        ({"bound": 1.0}, "bound: must be in (0, 1)"),
        ({"v_min": float("nan")}, "v_min: must be finite"),
        ({"delay": -1.0}, "delay: must be finite and >= 0"),
    ]:
        with pytest.raises(ValueError, match=msg.replace("(", r"\(").replace(")", r"\)")):
            ControllerParams(**kw)
    with pytest.raises(ValueError, match=r"velocity: expected shape \(2,\)"):
        DampingController(joints=2).learn([1.0, 2.0, 3.0], [0, 0], [0, 0])


# ------------------------------------------------------------------- in the simulated rig


def _scored_error(r):
    rel = np.abs(rendered_damping_of(r) / r.damping_ref - 1)
    m = (~r.saturated) & (np.abs(r.velocity) > 0.3) & (r.t[:, None] >= 2.0)
    return np.median(rel[m]), np.percentile(rel[m], 95)


def test_the_rig_in_closed_loop_renders_the_reference_its_open_loop_misses():
    err = {"model_error_C_p": -0.3, "model_error_C_a": 0.25, "model_error_mu_p": 0.2,
           "model_error_mu_a": -0.15}  # fmt: skip
    p = sim.RigParams(**err)
    ref = {"profile": "eq31"}
    open_ = sim.simulate(20.0, joints=2, seed=5, reference=ref, params=p)
    closed = sim.simulate(20.0, joints=2, seed=5, reference=ref, params=p, closed_loop=True)
    med_o, p95_o = _scored_error(open_)
    med_c, p95_c = _scored_error(closed)
    assert med_o > 0.03  # the model error matters open loop (3.7 % with this seed)
    assert med_c < 0.01 and p95_c < 0.05 and med_c < med_o / 5
    # the same hand and noise: only the force differs
    np.testing.assert_array_equal(open_.true_velocity, closed.true_velocity)
    assert closed.law_params.shape == (20000, 2, 4) and open_.law_params is None


def test_the_rigs_closed_loop_is_the_same_stepped_run_rewound_or_changed_live():
    p = sim.RigParams(model_error_C_p=0.2, model_error_mu_a=-0.2)
    whole = sim.Rig(p, joints=2, seed=3, closed_loop=True).run(3000)
    a = sim.Rig(p, joints=2, seed=3, closed_loop=True)
    rows = [a.step() for _ in range(1450)]
    a.set_reference({"profile": "constant", "value": 3.0})  # the same: recomputed from here
    rows += [a.step() for _ in range(1550)]
    np.testing.assert_array_equal(np.array([r.torque for r in rows]), whole.torque)
    np.testing.assert_array_equal(np.array([r.normal_force for r in rows]), whole.normal_force)
    b = sim.Rig(p, joints=2, seed=3, closed_loop=True)
    b.run(1300)
    b.rewind(1150)
    np.testing.assert_array_equal(b.run(1850).normal_force, whole.normal_force[1150:])


def test_the_rig_open_loop_with_learning_is_the_open_loop_rig_and_switches_live():
    p = sim.RigParams(model_error_mu_a=0.25)
    legacy = sim.Rig(p, seed=4).run(4000)
    learning = sim.Rig(p, seed=4, closed_loop=False)
    r = learning.run(4000)
    np.testing.assert_array_equal(r.normal_force, legacy.normal_force)
    np.testing.assert_array_equal(r.torque, legacy.torque)
    assert learning.controller_status() == ["open loop"]
    learning.set_closed_loop(True)
    assert learning.closed_loop is True
    later = learning.run(3000)
    assert learning.controller_status() == ["closed loop"]
    # the switch takes effect at once: from its first sample the law uses what was learned
    assert not np.array_equal(
        later.law_params[0, 0], sim.control.ControllerParams.of_rig(p).nominal
    )
    with pytest.raises(ValueError, match="closed_loop: must be True or False"):
        learning.set_closed_loop("yes")  # type: ignore[arg-type]
