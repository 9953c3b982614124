r"""Recursive least-squares damping estimator with directional and variable forgetting.

The dissipation torque is modelled as an odd polynomial of the damper velocity
:math:`\dot\phi` (eqs. 3-4) and its coefficients are tracked by RLS (eqs. 11-14) with the
Bittanti-modified exponential and directional forgetting covariance update (eqs. 17-18) and a
variable forgetting factor (eqs. 19-21). The damping is the polynomial's slope (eqs. 5-6).

For each joint and each sample :math:`i`:

.. math::

    v_j(i) &= \dot\phi(i)^{2j-1}, \quad v'_j(i) = (2j-1)\,\dot\phi(i)^{2j-2},
        \quad j = 1..n                                                        && (4), (6) \\
    \epsilon(i) &= \tau_d(i) - v^T(i)\,\hat w(i-1)                            && (11) \\
    \sigma(i) &= \lambda_c\,\sigma(i-1) + \epsilon^2(i)                       && (21) \\
    L(i) &= -\mathrm{round}\big(\rho\,\epsilon^2(i) / \sigma(i)\big)           && (20) \\
    \lambda(i) &= \lambda_{min} + (1 - \lambda_{min})\,2^{L(i)}               && (19) \\
    r(i) &= v^T(i)\,P(i-1)\,v(i)                                              && (12) \\
    k(i) &= P(i-1)\,v(i) / (1 + r(i))                                         && (13) \\
    \hat w(i) &= \hat w(i-1) + k(i)\,\epsilon(i)                              && (14) \\
    P(i) &= P(i-1) - c(i)\,\big(P(i-1) v(i)\big)\big(P(i-1) v(i)\big)^T + \delta I   && (17) \\
    D(i) &= v'^T(i)\,\hat w(i)                                                && (5)

with :math:`c = 1/(\beta^{-1} + r)`. Substituting eq. 18,
:math:`\beta = \lambda - (1-\lambda)/r`, gives the same update without the inverse of
:math:`\beta`, which is exactly zero when :math:`r = (1-\lambda)/\lambda`:

.. math::

    c = \frac{\lambda (1 + r) - 1}{\lambda\, r\, (1 + r)} \quad (r > 0), \qquad
    c = \frac{1}{1 + r} \quad (r \le 0,\ \beta = 1).

Eq. 18's second case is every :math:`r \le 0`, not only :math:`r = 0`: once :math:`P` is
indefinite (which the printed recursion reaches after winding up) :math:`r < 0`, and
:math:`c = 1/(1+r)` lets it recover, where :math:`c = 1` squared :math:`|r|` at every sample
(trace P 1e14 -> inf -> NaN within 8 samples).

The kernel computes the update with the regressor scaled by :math:`m = \max_q |v_q|`,
:math:`s = v/m`: :math:`c\,(Pv)(Pv)^T = c\,m^2\,(Ps)(Ps)^T` with
:math:`c\,m^2 = (1 - 1/(\lambda(1+r))) / (s^T P s)` for :math:`r > 0`. The same numbers in
exact arithmetic; in float64 it keeps :math:`r` from being subnormal: for
:math:`10^{-162} \lesssim |\dot\phi| \lesssim 10^{-154}` rad/s, :math:`r` of eq. 12 is subnormal
and the unscaled :math:`c` overflows to :math:`-\infty` (every variant turned NaN). Eq. 20 takes
:math:`L = 0` where :math:`\epsilon = 0` (the quotient is 0 for any :math:`\sigma > 0`; it is its
limit where :math:`\sigma` has underflowed to 0).

The order of eqs. 19-21 follows the paper: :math:`\sigma(i)` is updated with
:math:`\epsilon(i)` before it normalises :math:`\epsilon^2(i)` in eq. 20. ``round`` rounds half to
even (numpy's ``rint``).

Variants
--------
``"paper"`` is the recursion above and nothing else (with the paper's ``order=2`` it is the
printed algorithm; ``tests/test_estimator_rls.py`` holds it against a plain numpy transcription of
eqs. 11-21). ``"robust"`` (the default) adds:

1. **Rejected samples.** A non-finite velocity or torque, or one beyond ``v_max``/``tau_max``
   (a sensor spike or a broken cable), leaves ``w``, ``P`` and ``sigma`` untouched. The paper's
   recursion would put NaN into the state for ever.
2. **Dead zone around zero velocity** (``v_hold``). When the link is held still or reverses, the
   regressor :math:`v(i)` is nearly zero, so the sample carries no information on the slope, and
   the torque there is stiction, not the modelled odd polynomial (Fig. 4 of the paper). Samples
   with :math:`|\dot\phi| <` ``v_hold`` therefore do not update :math:`\hat w` (a dead-zone
   modification, Ioannou & Sun, *Robust Adaptive Control*, Sec. 8.5.4), so the damping shown
   while the link is held or reverses is the last estimate from real motion. The covariance
   recursion (eqs. 17-21) goes on, so that when the link moves again the estimator re-adapts as
   fast as the paper's; what would wind it up is bounded by safeguard 3. (With
   :math:`r \to 0`, :math:`c \to -(1-\lambda)/(\lambda r)` and eq. 17 multiplies :math:`P` by
   :math:`1/\lambda` along :math:`v` at every sample whatever the size of :math:`v`: the classic
   covariance wind-up of exponential forgetting under poor excitation: with the printed algorithm
   the damping estimate passes 1e3, or turns NaN, within seconds of holding the link still
   (``tests/test_estimator_rls.py``).)
3. **Bounded covariance** (``p_max``). While :math:`\mathrm{tr}\,P >` ``p_max`` the covariance is
   updated with :math:`\lambda = 1` (no forgetting), so :math:`P` cannot grow without bound under
   any excitation (:math:`\mathrm{tr}\,P \le` ``p_max`` :math:`/\lambda_{min} + n\delta`) (bounded-trace forgetting: Salgado, Goodwin & Middleton, *Int. J. Control*
   47(2), 1988; Kulhavý & Zarrop, *Int. J. Control* 58(4), 1993).
4. **Clipped error** (``outlier``). The a-priori error used to update :math:`\hat w` and
   :math:`\sigma` is clipped to ``outlier`` times its running RMS
   :math:`\sqrt{(1-\lambda_c)\,\sigma}`, a Huber-type M-estimator step (Huber, *Robust Statistics*,
   1981) that bounds the effect of a torque spike while a genuine change in damping still gets
   through within a few samples.
5. **Numerics for long runs.** :math:`P` is kept exactly symmetric (the upper triangle is computed
   and mirrored), and :math:`\sigma` is floored at 1e-300 so that eq. 20 never divides 0 by 0 after
   hours of exactly zero error. Both are float64 throughout.

Torque prediction
-----------------
``torque_est`` of the paper variant is the model's own a-posteriori torque
:math:`v^T(i)\,\hat w(i)` (eq. 30 scores it). Of the robust variant it comes from a second
recursion, the *torque model*: eqs. 11-21 with safeguards 1 and 3-5, the same parameters, on the
regressor of eq. 23 at the current normal force, the Coulomb-viscous line

.. math::

    h(i) = \big(\dot\phi(i),\ \mathrm{sign}\,\dot\phi(i)\big)^T, \qquad
    \hat\tau_d(i) = h^T(i)\,\hat w_\tau(i)                                  && (23), (11)\text{-}(21)

updated on every valid sample, the dead zone included (scaled by
:math:`m = \max(|\dot\phi|, 1)`, so that :math:`r` never underflows). Why a second model: the
damping model of ``order = 1`` with the dead zone predicts :math:`\hat w_1 \dot\phi`, near 0
where the link is held or reverses, while the measured torque there is the stiction and
pre-sliding plateau, :math:`(\mu_p + \mu_a F_n)` times a sign (Fig. 4 of the paper): on the
tuning rigs 97-100 % of the robust variant's excess squared torque error over the paper variant
was at :math:`|\dot\phi| < 0.15` rad/s (torque NRMSE 0.15-0.37 points worse on every run). The
plateau is what the sign regressor carries; the damping stays the slope of the order-1 model
(eq. 5): the sign term in the damping's own recursion made the damping worse (below, and issue
21). Measured on the tuning rigs (60 s, seeds 1-2): torque NRMSE 0.40-0.95 points *better*
than the paper variant's on every run (the alternatives, each in place of this: the paper's
:math:`(\dot\phi, \dot\phi^3)` without the dead zone: 0.0002-0.005 points worse on every run;
:math:`(\dot\phi, \dot\phi^3, \dot\phi^5)`: 0.0004-0.012 better; a smooth sign
:math:`\tanh(\dot\phi/v_c)`: 0.06-0.16 better at :math:`v_c = 0.05`, 0.19-0.42 at 0.005,
approaching the sign). The damping and its band do not depend on it.

Uncertainty
-----------
``damping_std`` of the paper variant is :math:`\sqrt{s^2\, v'^T P v'}` with
:math:`s^2 = (1-\lambda_c)\,\sigma`, the running mean square of the a-priori error: :math:`s^2 P`
approximates the covariance of :math:`\hat w` (Ljung, *System Identification*, 2nd ed.,
Sec. 11.2). That is the noise part only, and the error of the damping is mostly bias (the
rendered characteristic is not the model's: issue 21 measured the true damping within
:math:`\pm 2\sigma` on 23-27 % of the samples). The robust variant adds two terms in quadrature:

- **model error** (``band_offset`` :math:`k`, ``band_v_min`` :math:`v_b`): a *band monitor*, a
  Kalman filter of :math:`\tau_d = b\,\dot\phi + a\,\mathrm{sign}(\dot\phi) + e\,\dot\phi|\dot\phi|`
  with random walks on the slope :math:`b` (variance 1e-5 per sample), the offset :math:`a` and
  the curvature :math:`e` (1e-8 per sample each, so they are learned over tens of seconds) and an
  innovation variance forgotten with 0.999, updated on samples above :math:`v_b`. Where the
  controller's friction model is wrong, the rendered characteristic :math:`\tau(\dot\phi)` is not
  a line through the origin, and the order-1 estimate, its chord :math:`c = \tau/\dot\phi`,
  differs from its local slope by :math:`\dot\phi\,dc/d\dot\phi`; for the monitor's model that is
  :math:`e|\dot\phi| - a/|\dot\phi|`, the term of the band:

  .. math::

      \sigma_D^2 = s^2\, v'^T P v' + k^2\Big(e\,\bar v - \frac{a}{\bar v}\Big)^2 + (f\,D)^2,
          \qquad \bar v = \max(|\dot\phi|, v_b)

  The monitor only widens the band; it does not correct the estimate: subtracting the offset
  term reduced the error on the rigs it was tuned on (p95 26 % -> 9 % under controller mismatch)
  but *raised* it on rigs it was not tuned on (p95 18 % -> 35 %). With the offset alone (no
  curvature) the band held the rendered damping on only 52 % of the samples of one such rig.
- **floor** (``band_floor`` :math:`f`): a relative 1 %, the scale of what lags (piezo, velocity
  filter) do to the static slope.

Defaults (issue 21)
-------------------
Chosen on the project's rig and two variants of it (``vdamp_dash.bench.accuracy``'s
``TUNE_RIGS``, seeds 1-2), reported by ``vdamp bench paper`` on other rigs and seeds:

- ``order = 1`` (the paper: :math:`n = 2`). With :math:`n = 2`, :math:`D = w_1 + 3 w_2
  \dot\phi^2`: :math:`w_2` soaks up the low-speed Coulomb plateau and :math:`3\dot\phi^2`
  magnifies its error at speed (median 3.6 %, p95 19 % on eq. 31; bias about -2 % in every
  scenario). With :math:`n = 1` the estimate is the slope through the origin of the last tens of
  milliseconds, which is the rendered damping wherever the controller's model is exact (eq. 31:
  median 0.6 %, p95 1.6 %). Where it is not exact (15-30 % errors) it is the chord, not the local
  slope, of the rendered characteristic: median 4-5 %, p95 18-26 %; :math:`n = 2` does not do
  better (p95 25-30 %). A ``sign`` regressor for the Coulomb offset, as a third term of this
  recursion (fast forgetting cannot tell the offset from the slope within one stroke) or in a
  Kalman filter with a slow offset (the offset is contaminated by the samples where the piezo
  saturates, where the characteristic is :math:`(C_p + C_a F_{max}) \dot\phi + (\mu_p + \mu_a
  F_{max}) \mathrm{sign}\,\dot\phi`: -5 % bias with an exact controller), was worse.
- ``v_hold = 0.15`` rad/s, unchanged (:mod:`estimator.params` says why 0.06 was not taken).
- ``band_offset = 2``, ``band_floor = 0.01``, ``band_v_min = 0.3`` rad/s: on the tuned scenarios
  :math:`k = 1, f = 0.005` already puts the rendered damping within :math:`\pm 2\sigma_D` on
  >= 82 % of the scored samples of each; :math:`k = 2, f = 0.01` (>= 92 %) leaves a margin for
  rigs not tuned on.

Where the remaining damping error comes from, and what did not remove it (tuning rigs, 60 s,
seeds 1-2; figures are the worst run's median/p95 in %, exact controller on ``default`` and
``slow-piezo``, then the mismatch class on both):

- **Exact controller: the piezo lag after a reversal.** The p95 is set by ``slow-piezo``
  (``force_lag`` 6 ms: 3.3-3.8 % against 1.3-2.1 % on ``default``), in the first 200 ms after
  the link leaves the dead zone (bias -5 % in the first 50 ms, -3.8 % at 50-100 ms, -1.3 % at
  100-200 ms, under 0.2 % after), where it accelerates: the commanded force rises with the speed
  and the lagging force renders less than the static characteristic, which the order-1 chord
  of the last ~20 samples follows. Tried: not updating ``w`` for 30/60/100 ms after the dead zone
  (``slow-piezo`` p95 3.76 -> 3.28/3.41/6.65 but ``default`` 2.07 -> 2.16/2.96/5.19 and the
  mismatch p95 26.2 -> 26.7/28.1/35.8: the estimate from before the reversal is stale);
  ``v_hold`` 0.25/0.3/0.4 (p95 3.31/3.46/9.22 on ``slow-piezo``, 2.17/2.59/10.83 on
  ``default``); no covariance wind-up in the dead zone (lambda = 1 there: p95 3.58 on ``slow-piezo``, 2.04 on
  ``default``, mismatch 26.6); slower forgetting ``lambda_min`` 0.97/0.98 (worse everywhere: the error is lag, not
  noise) or 0.93 (no change); ``rho`` 1e2/1e4 (no better); the velocity delayed by 1-3 samples
  against the torque (best delay 2 on ``slow-piezo``, 2.30, but 0 on ``default``: a fixed delay
  is not right for both) and chosen online among 0-4 samples by the running a-priori error (the
  error picks 1 sample on ``default``, where 0 is right: p95 3.76 there, 3.10 on
  ``slow-piezo``); an acceleration regressor
  (2.07 -> 5.3-22 %); the torque prefiltered by the differentiator's low-pass (2.07 -> 12-27 %).
  Session 16 (p95 on ``default`` / ``slow-piezo``, then mismatch): samples weighted by
  :math:`1/(1 + (\kappa |\dot v_f| / \max(|\dot\phi|, v_{hold}))^2)` in eqs. 13 and 17 (no
  change up to :math:`\kappa = 50`, worse above: with forgetting, a chord whose ~20 samples are all
  accelerating is unchanged by weighting them alike; weighting the forgetting too: 2.33-40.9 /
  4.01-40.9); ``p_max`` 0.3-10 (``slow-piezo`` 3.32-3.75 but ``default`` up to 2.30 and mismatch
  up to 27.2); a fixed fractional velocity delay of 0.5-1.5 samples (``slow-piezo`` 3.32 -> 2.54
  but ``default`` 2.17 -> 2.76 and its median towards 1 %); the delay learnt online, by a slow
  RLS of the lead (drifts: 12.6-24.8) or by nulling, stroke by stroke, the hysteresis a lag
  leaves between the accelerating and the decelerating leg (tuning rigs 2.09 / 2.81, mismatch
  unchanged, but held-out no better: exact 1.30/3.83 -> 1.32/3.90 %, mismatch 18.29 -> 17.91 %:
  the held-out worst runs, ``soft-plates``, learn a delay of 0 and their error is not a lag).
- **Exact controller: the median is a hysteresis of two lags of opposite sign** (session 17;
  development rigs ``velocity_tau`` 0.012 s, ``torque_noise`` 0.05, and the same with
  ``v_stribeck`` 0.1, ``force_lag`` 4 ms: 0.83/2.51 and 0.74/2.46, mismatch 26.4/26.2). The error
  is not noise (the bias is -0.1 to -0.2 %, slower forgetting is worse) but odd in the
  acceleration: above 1 rad/s the estimate is +0.6 to +0.9 % while the link accelerates and -0.6 to
  -1.0 % while it decelerates (``default``, the 12 ms rig), at 0.3-0.6 rad/s on ``slow-piezo`` -1.6
  to -1.8 / +1.1 to +1.2 %. The plant's viscous torque :math:`C(F_n)\dot\phi` acts on the true
  velocity, which the differentiator's output lags by :math:`2\tau_v`, and the Coulomb term on the
  force, which lags the command by :math:`\tau_F`; to first order the torque is
  :math:`D\,(\dot\phi + \kappa(\dot\phi)\,\ddot\phi)` with
  :math:`\kappa = 2\tau_v\,s - \tau_F\,(1 - s)`, :math:`s = \rho|\dot\phi| / (1 + \rho|\dot\phi|)`
  the viscous share of the rendered torque, :math:`\rho = C_a/\mu_a` (0.23 s/rad, Table I), and the
  order-1 chord is :math:`D\,(1 + 2\tau_v \bar u_1 - \tau_F \bar u_2)`,
  :math:`\bar u_{1,2} = \sum \lambda^k \dot\phi\,\ddot\phi\,(s, 1 - s) / \sum \lambda^k \dot\phi^2`.
  Fitted per run against the rendered damping, :math:`2\tau_v` and :math:`\tau_F` come out as the
  rigs' own (20 samples at ``velocity_tau`` 10 ms, 24.6 at 12 ms; 2.6 at ``force_lag`` 3 ms, 5.3 at
  6 ms), and removing the term would bring ``constant`` from 0.44/1.32 to 0.12/0.48, ``slow-piezo``
  ``eq31`` from 0.62/3.25 to 0.44/1.43, the 12 ms rig's ``eq31`` from 0.75/2.14 to 0.42/1.57. Not
  errors-in-variables: the velocity noise is 2-5e-6 of :math:`\dot\phi^2` (a bias of 5e-4 %), and
  an instrumental-variable chord (instrument :math:`\dot\phi(i-d)`, d = 0-5) is unchanged
  (0.70/2.07, 0.72/3.77-3.79). What did not turn it into a correction: the regressor
  :math:`\dot\phi + \kappa\,(\dot\phi(i) - \dot\phi(i-1))` in eqs. 11-17 with fixed lags
  :math:`(2\tau_v, \tau_F)` = (20, 3) samples: 0.50/1.79, 0.83/3.07, mismatch 27.0/25.9; (20, 4):
  0.62/2.37, 0.67/2.31, mismatch 27.5/26.3, the 12 ms rig 0.77/2.93; :math:`\rho` 0.15 or 0.36
  instead of Table I's: 0.92/3.10 on ``default`` or 1.06/3.38 on ``slow-piezo``; held out, (20, 4)
  run once: exact 1.30/3.83 -> 1.34/3.66 (``stiff-plates`` p95 1.73 -> 2.46), mismatch 18.29 ->
  17.49: the correction is right only with the rig's own lags and :math:`\rho`: with each tuning
  rig's own lags (20, 3) and (20, 6) it gives 0.50/1.79 and 0.54/1.91, the 12 ms rigs with (24, 3)
  and (24, 4) 0.50/1.89 and 0.52/1.99, but the mismatch p95 27.0-27.3 (from 25.4-26.4); not taken:
  the estimator would need the rig's lags as parameters, and the mismatch is worse. The lags learnt
  online: the fast chord absorbs the hysteresis, so only the chord's variation with :math:`\bar u`
  shows them, and it is confounded with changes of the damping and, under mismatch, with its speed
  dependence: an RLS of the estimate on :math:`(1, D\bar u_1, D\bar u_2)` at forgetting
  0.9995-0.9999 (:math:`2\tau_v` learnt -137 to +25 samples; 1.46-1.57/6.8-8.2); a slope on
  :math:`\bar u` per speed band (``constant`` 0.44/1.32 -> 0.19/0.89 but ``eq31``, ``steps`` and
  ``holds`` worse: worst 0.79-1.12/4.0-6.8); the relative deviation from a 0.3-1 s low-pass
  (1.13-1.63/8.0-9.5); a Kalman filter with the level as a random walk and the mismatch's speed
  terms :math:`D/|\dot\phi|, D|\dot\phi|` (:math:`2\tau_v` -42 to +43 samples; 0.80-1.20/3.2-5.6);
  the lags chosen from a grid by the a-priori error (least at :math:`2\tau_v = 0` on every run: the
  differenced velocity adds noise to the regressor). A fixed lead, the torque delayed by 1/2
  samples: 0.64/2.30, 0.84/4.80 / 0.66/3.08, 1.02/5.84 (the lead the differentiator wants at speed
  is the wrong sign where the piezo lag dominates).
- **Several forgetting factors in parallel** (session 17): order-1 chords at ``lambda_min`` (0.9,
  0.95, 0.98) or (0.93, 0.95, 0.97), chosen or blended (softmax of the log error) by their running
  a-priori squared error (forgetting 0.99 or 0.999, penalty 0-5 % per slower chord):
  0.69-0.73/2.05-2.19, 0.66-0.75/3.74-3.95, mismatch 25.8-26.2/25.3-25.8, no change: the a-priori
  error is set by the noise and the reversals, not by which chord is right (slower forgetting alone
  is worse everywhere: 0.97 gives 0.78/3.08, 0.87/4.64).
- **Mismatch: the chord is not the local slope.** The residual Coulomb offset :math:`a` of the
  controller's wrong friction model makes the chord :math:`D + a/|\dot\phi|`: bias +16 % at
  0.3-0.6 rad/s, +6 % at 0.6-1, -1.5 % at 1-2 (the curvature). Subtracting the band monitor's
  :math:`a/\bar v` (and its curvature term) brings the mismatch p95 from 26 % to 14 % (to 33 %
  with the curvature) but the exact controller's from 2-4 % to 28 % (71 %): with an exact
  controller the global characteristic is not a line through the origin either (the force is 0
  below the minimum speed of eq. 27 and clamped at its maximum), so a global offset is not the
  local one. The torque model's slope ("Torque prediction") as the damping: median 7-15 %, p95 35-50 %
  (slope and offset cannot be told apart within one stroke at lambda 0.95-0.995).
  Session 16: the local slope :math:`c + |\dot\phi|\,dc/d|\dot\phi|` from a ridge regression of
  the chord on the speed within each stroke (best: exact 1.20/20.7 %, mismatch 6.91/31.0 %: the
  fast chord lags the stroke, so its variation with speed is the two legs', not the offset's); a
  local line :math:`b\dot\phi + a\,\mathrm{sign}\,\dot\phi` whose slope is used only where the
  offset is significant (t-statistic above 1-30: exact p95 >= 55 %, the kinks where the force is 0
  or clamped are significant offsets too); increments :math:`\Delta\tau/\Delta\dot\phi` over 10-60
  samples (mismatch 23.3-24.2 % only where exact goes to 18.8-19.8 %).
  Session 19: the chord's elasticity :math:`e = d\ln c / d\ln|\dot\phi|` learnt slowly
  (kernel-weighted local line of :math:`\ln c` on :math:`\ln|\dot\phi|` over 24 speed bins,
  forgotten over 3-10 s, bandwidth 0.2-0.4 in :math:`\ln|\dot\phi|`, with :math:`\ln c` taken
  relative to its 0.3-1 s low-pass so that the reference's own change is not read as speed
  dependence) and applied as :math:`D = c\,(1 + e)`: mismatch p95 20.3-20.6 % at best, but the
  exact controller's 0.71/2.07 -> 7.1/19.2 % (without the low-pass: 10-33/34-51 %): a local slope
  over a narrow speed range is noisy, and its kernel straddles the clamp at the maximum force.
  Reporting below 0.4-0.8 rad/s the last estimate from above it (the recursion unchanged):
  mismatch p95 26.2 -> 26.8-37.7 %, exact 2.07 -> 10.2-63 % (the reference moves on meanwhile);
  held for 0.1-0.5 s at most: mismatch 24.1-25.6 %, exact 2.13-2.90 / 3.67-3.89 %.
  The chord taken not through the origin but through an anchor, the mean torque of the latest
  samples at 0.15-0.35 rad/s of the same direction (the secant, which a Coulomb offset does not
  bias): mismatch p95 19.7-41.9 %, exact 30-46 % (the anchor sits where the force is 0 or still
  rising after a reversal, and the speeds near it divide its error).

References
----------
N. Kashiri et al., "Real-Time Damping Estimation for Variable Impedance Actuators", IIT
(shared/paper/real-time-damping-estimation.txt).
S. Bittanti, P. Bolzern, M. Campi, "Exponential convergence of a modified directional forgetting
identification algorithm", Systems & Control Letters 14(2), 1990.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from estimator.params import RESET_FIELDS, EstimatorParams

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

_SIGMA_FLOOR = 1e-300


@dataclass(slots=True)
class Estimate:
    """What the estimator says about one sample (shape (J,)) or a block (shape (T, J)).

    Not frozen: made once per sample at 1 kHz, and a frozen dataclass costs four times as much
    to make (its ``__init__`` goes through ``object.__setattr__``). Treat it as read-only.

    Attributes
    ----------
    damping : D(i) = v'(i)^T w(i), eq. 5, in N·m·s/rad.
    torque_est : the model's dissipation torque after the update, in N·m: v(i)^T w(i) (variant
        "paper"), the torque model's h(i)^T w_tau(i) (variant "robust"; module docstring,
        "Torque prediction").
    weights : w(i), n coefficients per joint (shape (..., n)); w_j in N·m·(s/rad)^(2j-1).
    forgetting : lambda(i), eq. 19 (1.0 where the sample did not update the estimator).
    error : epsilon(i), the a-priori prediction error of eq. 11, in N·m.
    damping_std : approximate 1-sigma uncertainty of ``damping`` (module docstring).
    updated : whether the sample updated w (always True for variant "paper"; False for a
        rejected sample or one in the dead zone of the robust variant).
    """

    damping: FloatArray
    torque_est: FloatArray
    weights: FloatArray
    forgetting: FloatArray
    error: FloatArray
    damping_std: FloatArray
    updated: BoolArray


@dataclass(frozen=True)
class EstimatorState:
    """The whole state of a :class:`DampingEstimator`: enough to continue a run exactly.

    Attributes
    ----------
    weights : w, shape (J, n).
    covariance : P, shape (J, n, n), symmetric positive definite.
    sigma : the error energy of eq. 21, shape (J,).
    last_v : the last valid velocity, shape (J,): what the robust variant evaluates the damping
        at when a sample is rejected.
    """

    weights: FloatArray
    covariance: FloatArray
    sigma: FloatArray
    last_v: FloatArray
    #: the band monitor's state (module docstring, "Uncertainty"), shape (J, 10): slope, offset,
    #: curvature, the upper triangle of their covariance, the innovation variance;
    #: their covariance P11, P10, P00, the innovation variance; None: start it afresh
    band: FloatArray | None = None
    #: the torque model's state (module docstring, "Torque prediction"), shape (J, 6): its two
    #: coefficients (slope, Coulomb offset), the upper triangle of their covariance (00, 01, 11),
    #: its error energy; None: start it afresh
    torque: FloatArray | None = None

    def to_dict(self) -> dict[str, list]:
        out = {name: getattr(self, name).tolist() for name in _STATE_FIELDS}
        for name in _AUX_FIELDS:
            value = getattr(self, name)
            if value is not None:
                out[name] = value.tolist()
        return out


_STATE_FIELDS = ("weights", "covariance", "sigma", "last_v")
#: the optional parts of the state (robust variant): the band monitor and the torque model
_AUX_FIELDS = ("band", "torque")
#: the torque model's state size: w (2), the upper triangle of P (3), sigma
_TORQUE_SIZE = 6
#: faster samples (rad/s; possible only with v_max above it) leave the torque model untouched:
#: h^T P h would overflow
_TORQUE_V_MAX = 1e100
#: the band monitor's initial state: theta = 0, covariance diag(10, 1, 1), innovation variance 1
_BAND0 = (0.0, 0.0, 0.0, 10.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0)
_BAND_SIZE = len(_BAND0)
#: where element (a, b) of the band monitor's covariance is in its state (the kernel writes
#: these indices out)
_BAND_IDX = np.array([[3, 4, 5], [4, 6, 7], [5, 7, 8]])
#: its random walks per sample: slope (N m s/rad)^2, offset (N m)^2, curvature
#: (N m s^2/rad^2)^2; and the forgetting factor of its innovation variance
_BAND_Q = np.array([1e-5, 1e-8, 1e-8])
_BAND_LAMBDA_R = 0.999


#: the order of the kernel's parameter array (``DampingEstimator._kernel_params``)
_KERNEL_PARAMS = (
    "robust",
    "lambda_min",
    "lambda_c",
    "rho",
    "delta",
    "v_hold",
    "p_max",
    "outlier",
    "v_max",
    "tau_max",
    "band_offset",
    "band_floor",
    "band_v_min",
)


# error_model="numpy": a division by zero gives inf or NaN as IEEE 754 says (and as the paper's
# recursion does: eq. 20 divides by sigma, exactly 0 after a run of exactly zero errors with
# lambda_c < 0.5), which the finiteness check below reports (the caller resets); numba's default
# ("python") raises ZeroDivisionError from the middle of the block, leaving the state half
# updated, and again at every later sample.
@numba.njit(cache=True, nogil=True, error_model="numpy")
def _rls_block(vel, tau, w, P, sigma, last_v, band, tmod, prm, out, out_w, out_u):
    """Run the recursion over a (T, J) block in place on the state (w, P, sigma, last_v, band,
    tmod: the torque model's).

    ``prm`` holds the parameters in the order of :data:`_KERNEL_PARAMS` (``robust`` as 1.0 or
    0.0); the outputs go to ``out`` (5, T, J: damping, torque_est, forgetting, error,
    damping_std), ``out_w`` (T, J, n) and ``out_u`` (T, J). Few arguments, because each one
    costs the call about 0.15 µs, more than the recursion of one sample and joint.

    Returns whether the state is finite afterwards (every number of w, P and sigma), and the
    largest magnitude among the outputs (inf if one of them is not finite)."""
    robust = prm[0] != 0.0
    lambda_min, lambda_c, rho, delta, v_hold = prm[1], prm[2], prm[3], prm[4], prm[5]
    p_max, outlier, v_max, tau_max = prm[6], prm[7], prm[8], prm[9]
    band_offset, band_floor, band_v_min = prm[10], prm[11], prm[12]
    out_d, out_t, out_l, out_e, out_s = out[0], out[1], out[2], out[3], out[4]
    T, J = vel.shape
    n = w.shape[1]
    v = np.empty(n)
    vp = np.empty(n)
    pv = np.empty(n)
    sv = np.empty(n)
    peak = 0.0  # the largest |output| (damping, torque_est, weights, error, damping_std)
    outputs = 0.0  # their sum (with the forgetting factors): not finite if one of them is not
    for i in range(T):
        for j in range(J):
            x = vel[i, j]
            y = tau[i, j]
            use = True  # a valid sample: the recursion runs
            hold = False  # in the dead zone: w is not updated
            if robust:
                if not (np.isfinite(x) and np.isfinite(y)) or abs(x) > v_max or abs(y) > tau_max:
                    x = last_v[j]
                    y = np.nan
                    use = False
                else:
                    hold = abs(x) < v_hold
                    last_v[j] = x
            # Regressors, eqs. 4 and 6.
            x2 = x * x
            p_odd = x
            p_even = 1.0
            for q in range(n):
                v[q] = p_odd
                vp[q] = (2 * q + 1) * p_even
                p_odd *= x2
                p_even *= x2
            # A-priori error, eq. 11.
            pred = 0.0
            for q in range(n):
                pred += v[q] * w[j, q]
            eps = y - pred
            lam = 1.0
            if use:
                e_u = eps
                if robust and outlier > 0.0:
                    bound = outlier * np.sqrt((1.0 - lambda_c) * sigma[j])
                    if e_u > bound:
                        e_u = bound
                    elif e_u < -bound:
                        e_u = -bound
                # Eqs. 21, 20, 19 (rho * 0 / sigma is 0 for any sigma: L = 0 at eps = 0,
                # also where sigma has underflowed to 0 and the quotient would be 0 / 0).
                sig = lambda_c * sigma[j] + e_u * e_u
                if robust and sig < _SIGMA_FLOOR:
                    sig = _SIGMA_FLOOR
                sigma[j] = sig
                L = -np.rint(rho * e_u * e_u / sig) if e_u != 0.0 else 0.0
                lam = lambda_min + (1.0 - lambda_min) * 2.0**L
                # Eqs. 12-14 with the regressor scaled by m = max_q |v_q|: s = v / m,
                # P s and s^T P s keep full precision when r = m^2 s^T P s is subnormal
                # or underflows (|phidot| < 1e-154), and r > 0 exactly when s^T P s > 0.
                m = 0.0
                for q in range(n):
                    if abs(v[q]) > m:
                        m = abs(v[q])
                for q in range(n):
                    sv[q] = v[q] / m if m > 0.0 else 0.0  # (1 / m overflows for subnormal m)
                rs = 0.0
                for a in range(n):
                    acc = 0.0
                    for b in range(n):
                        acc += P[j, a, b] * sv[b]
                    pv[a] = acc  # P s
                    rs += sv[a] * acc
                r = rs * m * m
                if not hold:
                    for a in range(n):
                        w[j, a] += pv[a] * m / (1.0 + r) * e_u
                # Eqs. 17-18 without beta^-1 (module docstring): P -= g (P s)(P s)^T
                if robust and lam < 1.0 and rs > 0.0:
                    trace = 0.0
                    for a in range(n):
                        trace += P[j, a, a]
                    if trace > p_max:
                        lam = 1.0  # safeguard 3: no forgetting while tr P > p_max
                if rs > 0.0:
                    g = (1.0 - 1.0 / (lam * (1.0 + r))) / rs  # c m^2, c of eq. 18, r > 0
                else:
                    g = m * m / (1.0 + r)  # c m^2 with beta = 1 (r <= 0): c = 1 / (1 + r)
                if robust:
                    for a in range(n):
                        for b in range(a, n):
                            val = P[j, a, b] - g * pv[a] * pv[b]
                            if a == b:
                                val += delta
                            P[j, a, b] = val
                            P[j, b, a] = val
                else:
                    for a in range(n):
                        for b in range(n):
                            P[j, a, b] -= g * pv[a] * pv[b]
                        P[j, a, a] += delta
            # The band monitor (robust; module docstring, "Uncertainty"): a Kalman filter of
            # tau = b v + a sign(v) with random walks on b and a, updated above band_v_min.
            if robust:
                # state band[j]: theta = (b, a, e) at 0..2, the upper triangle of its
                # covariance (00, 01, 02, 11, 12, 22) at 3..8, the innovation variance at 9
                band[j, 3] += _BAND_Q[0]
                band[j, 6] += _BAND_Q[1]
                band[j, 8] += _BAND_Q[2]
                if use and abs(x) >= band_v_min:
                    sg = 1.0 if x > 0.0 else -1.0
                    h0, h1, h2 = x, sg, x * abs(x)
                    e_b = y - (h0 * band[j, 0] + h1 * band[j, 1] + h2 * band[j, 2])
                    if outlier > 0.0:
                        lim = outlier * np.sqrt(band[j, 9])
                        if e_b > lim:
                            e_b = lim
                        elif e_b < -lim:
                            e_b = -lim
                    # (written out: the same operations in the same order as the loops
                    # over _BAND_IDX, without the index look-ups)
                    c00, c01, c02 = band[j, 3], band[j, 4], band[j, 5]
                    c11, c12, c22 = band[j, 6], band[j, 7], band[j, 8]
                    g0 = c00 * h0 + c01 * h1 + c02 * h2
                    g1 = c01 * h0 + c11 * h1 + c12 * h2
                    g2 = c02 * h0 + c12 * h1 + c22 * h2
                    S = band[j, 9] + h0 * g0 + h1 * g1 + h2 * g2
                    band[j, 0] += g0 / S * e_b
                    band[j, 1] += g1 / S * e_b
                    band[j, 2] += g2 / S * e_b
                    c00 -= g0 * g0 / S
                    c11 -= g1 * g1 / S
                    c22 -= g2 * g2 / S
                    band[j, 3] = 0.0 if c00 < 0.0 else c00  # keep the diagonal >= 0 (rounding)
                    band[j, 4] = c01 - g0 * g1 / S
                    band[j, 5] = c02 - g0 * g2 / S
                    band[j, 6] = 0.0 if c11 < 0.0 else c11
                    band[j, 7] = c12 - g1 * g2 / S
                    band[j, 8] = 0.0 if c22 < 0.0 else c22
                    r_b = _BAND_LAMBDA_R * band[j, 9] + (1.0 - _BAND_LAMBDA_R) * e_b * e_b
                    band[j, 9] = r_b if r_b > _SIGMA_FLOOR else _SIGMA_FLOOR
            # The torque model (robust; module docstring, "Torque prediction"): eqs. 11-21
            # with the safeguards on h = (phidot, sign phidot), on every valid sample.
            sg_t = 0.0
            if robust:
                sg_t = 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)
                if use and abs(x) <= _TORQUE_V_MAX:
                    e_t = y - (x * tmod[j, 0] + sg_t * tmod[j, 1])
                    # (the clip compares squares: a square root only where it clips)
                    b2 = outlier * outlier * (1.0 - lambda_c) * tmod[j, 5]
                    if outlier > 0.0 and e_t * e_t > b2:
                        e_t = np.sqrt(b2) if e_t > 0.0 else -np.sqrt(b2)
                    sig = lambda_c * tmod[j, 5] + e_t * e_t
                    if sig < _SIGMA_FLOOR:
                        sig = _SIGMA_FLOOR
                    tmod[j, 5] = sig
                    # eq. 19 with 2^L by ldexp (exact, as pow is); 2^L = 0 in float64 for
                    # L < -1074
                    lam_t = lambda_min
                    q_t = np.rint(rho * e_t * e_t / sig)
                    if q_t <= 1074.0:
                        lam_t += (1.0 - lambda_min) * math.ldexp(1.0, -int(q_t))
                    # eqs. 12-14, 17-18 on h = (phidot, sign phidot): unscaled, since |h_2| = 1
                    # keeps r = h^T P h >= P_22 > 0 from underflowing and |phidot| <=
                    # _TORQUE_V_MAX keeps it from overflowing; h = 0 at phidot = 0, where only
                    # delta I is added, as eq. 17 gives for v = 0
                    if sg_t != 0.0:
                        q0 = tmod[j, 2] * x + tmod[j, 3] * sg_t
                        q1 = tmod[j, 3] * x + tmod[j, 4] * sg_t
                        r = x * q0 + sg_t * q1
                        inv = 1.0 / (1.0 + r)
                        tmod[j, 0] += q0 * inv * e_t
                        tmod[j, 1] += q1 * inv * e_t
                        if lam_t < 1.0 and tmod[j, 2] + tmod[j, 4] > p_max:
                            lam_t = 1.0
                        g = (1.0 - inv / lam_t) / r if r > 0.0 else inv
                        tmod[j, 2] -= g * q0 * q0
                        tmod[j, 3] -= g * q0 * q1
                        tmod[j, 4] -= g * q1 * q1
                    tmod[j, 2] += delta
                    tmod[j, 4] += delta
            # Outputs: eq. 5, the a-posteriori torque, the uncertainty.
            d = 0.0
            t_est = 0.0
            for q in range(n):
                d += vp[q] * w[j, q]
                t_est += v[q] * w[j, q]
            if robust:
                t_est = x * tmod[j, 0] + sg_t * tmod[j, 1]
            for q in range(n):
                out_w[i, j, q] = w[j, q]
                a_w = abs(w[j, q])
                if a_w > peak:
                    peak = a_w
            quad = 0.0
            for a in range(n):
                acc = 0.0
                for b in range(n):
                    acc += P[j, a, b] * vp[b]
                quad += vp[a] * acc
            s2 = (1.0 - lambda_c) * sigma[j]
            e_out = eps if np.isfinite(y) else 0.0
            var = s2 * quad if quad > 0.0 else 0.0
            if robust:
                ax_b = max(abs(x), band_v_min)
                bias = band_offset * (band[j, 2] * ax_b - band[j, 1] / ax_b)
                rel = band_floor * d
                var += bias * bias + rel * rel
            s_out = np.sqrt(var)
            out_d[i, j] = d
            out_t[i, j] = t_est
            out_l[i, j] = lam
            out_e[i, j] = e_out
            out_s[i, j] = s_out
            out_u[i, j] = use and not hold
            outputs += d + t_est + lam + e_out + s_out
            for a_o in (abs(d), abs(t_est), abs(e_out), s_out):
                if a_o > peak:
                    peak = a_o
    if not np.isfinite(outputs):
        peak = np.inf  # (a NaN fails every comparison: a max() would lose it)
    # NaN and inf propagate through the recursion, so the final state tells whether any did.
    total = 0.0
    for j in range(J):
        total += sigma[j]
        for q in range(_BAND_SIZE):
            total += band[j, q]
        for q in range(_TORQUE_SIZE):
            total += tmod[j, q]
        for a in range(n):
            total += w[j, a]
            for b in range(n):
                total += P[j, a, b]
    return np.isfinite(total), peak


def compile_kernel() -> bool:
    """Compile :func:`_rls_block` for the arguments every caller gives it, or load it from
    numba's on-disk cache; True if it had to be compiled (no usable cached copy).

    :meth:`DampingEstimator.update` and :meth:`DampingEstimator.run` pass the same types
    (C-contiguous float64 arrays, a bool array for ``out_u``), so one signature serves every
    joint count and block length. Compiling takes seconds, once per install (numba caches the
    machine code on disk); loading takes tens of milliseconds. Either holds the interpreter's
    lock, so a real-time service calls this before its clock starts, not on its first sample.
    """
    misses = sum(_rls_block.stats.cache_misses.values())
    DampingEstimator(EstimatorParams(), 1).update(0.0, 0.0)
    return sum(_rls_block.stats.cache_misses.values()) > misses


class DampingEstimator:
    """Real-time damping estimator of the paper (module docstring), vectorised over J joints.

    Parameters
    ----------
    params : EstimatorParams, optional
        Defaults to ``EstimatorParams()`` (the paper's settings, variant "robust").
    joints : int
        Number of independent joints J, each with its own w, P and sigma.

    Examples
    --------
    >>> est = DampingEstimator(EstimatorParams(), joints=1)
    >>> out = est.run(velocity, torque)      # arrays (T,) or (T, J)
    >>> out.damping[-1]
    """

    def __init__(self, params: EstimatorParams | None = None, joints: int = 1) -> None:
        if isinstance(joints, bool) or not isinstance(joints, int | np.integer) or joints < 1:
            raise ValueError(f"joints: must be an integer >= 1, got {joints!r}")
        self._params = params if params is not None else EstimatorParams()
        if not isinstance(self._params, EstimatorParams):
            raise ValueError("params: must be an EstimatorParams")
        self.joints = int(joints)
        #: (params, the kernel's parameter arguments), recomputed when the params change
        self._kernel_params: tuple[EstimatorParams | None, FloatArray] = (None, np.empty(0))
        self.reset()

    # -- state -------------------------------------------------------------------------------
    @property
    def params(self) -> EstimatorParams:
        return self._params

    @property
    def weights(self) -> FloatArray:
        """Current w, shape (J, n) (a copy)."""
        return self._w.copy()

    @property
    def covariance(self) -> FloatArray:
        """Current P, shape (J, n, n) (a copy)."""
        return self._P.copy()

    @property
    def sigma(self) -> FloatArray:
        """Current error energy sigma of eq. 21, shape (J,) (a copy)."""
        return self._sigma.copy()

    def reset(self) -> None:
        """Back to w(0) = w0, P(0) = p0 I, sigma(0) = sigma0 for every joint."""
        p, n, J = self._params, self._params.order, self.joints
        self._w = np.full((J, n), p.w0, dtype=np.float64)
        self._P = np.tile(np.eye(n) * p.p0, (J, 1, 1))
        self._sigma = np.full(J, p.sigma0, dtype=np.float64)
        self._last_v = np.zeros(J, dtype=np.float64)
        self._band = np.tile(np.array(_BAND0), (J, 1))
        self._torque = self._torque0()
        #: whether w, P and sigma are all finite; None: not known (state_is_finite computes it)
        self._finite: bool | None = None
        #: the largest magnitude among the outputs of the last update or run (damping,
        #: torque_est, weights, error, damping_std), inf if one was not finite; a service
        #: bounding what it publishes can skip its own checks when this is within its bound
        self.last_peak = math.inf

    def state_is_finite(self) -> bool:
        """True if every number of w, P and sigma is finite (known from the last run: free)."""
        finite = self._finite
        if finite is None:
            total = self._w.sum() + self._P.sum() + self._sigma.sum()
            total += self._band.sum() + self._torque.sum()
            finite = self._finite = math.isfinite(total)
        return finite

    def get_state(self) -> EstimatorState:
        """A copy of the state (w, P, sigma, last velocity, band monitor, torque model)."""
        return EstimatorState(
            self._w.copy(),
            self._P.copy(),
            self._sigma.copy(),
            self._last_v.copy(),
            self._band.copy(),
            self._torque.copy(),
        )

    def _torque0(self) -> FloatArray:
        """The torque model's initial state: w = (w0, w0), P = p0 I, sigma = sigma0."""
        p = self._params
        row = (p.w0, p.w0, p.p0, 0.0, p.p0, p.sigma0)
        return np.tile(np.array(row, dtype=np.float64), (self.joints, 1))

    def set_state(self, state: EstimatorState | None = None, **arrays: npt.ArrayLike) -> None:
        """Continue from a saved state: an :class:`EstimatorState` or its fields as keywords.

        Shapes must fit this estimator's joints and order and every value must be finite, with
        ``sigma > 0``; otherwise ValueError names the field and the state is left as it was.
        ``band`` (the band monitor, shape (J, 10)) and ``torque`` (the torque model, shape
        (J, 6)) may be left out: they then start afresh.
        """
        if state is not None:
            arrays = {name: getattr(state, name) for name in _STATE_FIELDS}
            for name in _AUX_FIELDS:
                if getattr(state, name) is not None:
                    arrays[name] = getattr(state, name)
        J, n = self.joints, self._params.order
        shapes = {"weights": (J, n), "covariance": (J, n, n), "sigma": (J,), "last_v": (J,)}
        for name, size in zip(_AUX_FIELDS, (_BAND_SIZE, _TORQUE_SIZE), strict=True):
            if name in arrays:
                shapes[name] = (J, size)
        unknown = set(arrays) - set(shapes)
        if unknown:
            raise ValueError(f"{sorted(unknown)[0]}: not an estimator state field")
        new = {}
        for name, shape in shapes.items():
            if name not in arrays:
                raise ValueError(f"{name}: missing from the state")
            a = np.array(arrays[name], dtype=np.float64)
            if a.shape != shape:
                raise ValueError(f"{name}: shape {a.shape}, this estimator needs {shape}")
            if not np.isfinite(a).all():
                raise ValueError(f"{name}: not finite")
            new[name] = a
        if (new["sigma"] <= 0).any():
            raise ValueError("sigma: must be > 0")
        if "torque" in new and (new["torque"][:, 5] <= 0).any():
            raise ValueError("torque: its error energy (column 5) must be > 0")
        self._w, self._P = new["weights"], new["covariance"]
        self._sigma, self._last_v = new["sigma"], new["last_v"]
        self._band = new["band"] if "band" in new else np.tile(np.array(_BAND0), (J, 1))
        self._torque = new["torque"] if "torque" in new else self._torque0()
        self._finite = True

    def set_params(self, params: EstimatorParams | None = None, **changes: object) -> bool:
        """Change parameters live; returns True if the state had to be reset.

        Either a whole ``params`` or keyword ``changes`` (validated by
        :meth:`EstimatorParams.replace`, which raises ValueError naming a bad field; the current
        parameters are then kept). The state (w, P, sigma) is kept unless the ``order`` changes,
        which changes its size. ``p0``, ``w0`` and ``sigma0`` take effect at the next reset.
        """
        new = params if params is not None else self._params.replace(**changes)
        if not isinstance(new, EstimatorParams):
            raise ValueError("params: must be an EstimatorParams")
        needs_reset = any(getattr(new, f) != getattr(self._params, f) for f in RESET_FIELDS)
        self._params = new
        if needs_reset:
            self.reset()
        return needs_reset

    # -- estimation --------------------------------------------------------------------------
    def update(self, velocity: npt.ArrayLike, torque: npt.ArrayLike) -> Estimate:
        """One sample of J joints (arrays of shape (J,), or scalars when J = 1)."""
        J = self.joints
        tv, tt = type(velocity), type(torque)
        if (
            (tv is list or tv is np.ndarray)
            and (tt is list or tt is np.ndarray)
            and len(velocity) == J
            and len(torque) == J
        ) or (J == 1 and tv is float and tt is float):
            # the per-sample path of the services (1 kHz): no reshaping, no shape checks beyond
            # the lengths; a value that is not a number still raises in the assignment
            vt = np.empty((2, 1, J))
            vt[0, 0], vt[1, 0] = velocity, torque
            d, t, w, lam, e, sd, u = self._run(vt[0], vt[1])
            return Estimate(d[0], t[0], w[0], lam[0], e[0], sd[0], u[0])
        vel = np.asarray(velocity, dtype=np.float64).reshape(1, -1)
        tau = np.asarray(torque, dtype=np.float64).reshape(1, -1)
        self._check_block(vel, tau)
        out = self._run(vel, tau)
        return Estimate(*(a[0] for a in out))

    def run(self, velocity: npt.ArrayLike, torque: npt.ArrayLike) -> Estimate:
        """A block of T samples, arrays (T,) or (T, J), continuing from the current state.

        Returns arrays with a leading T axis: (T, J) (weights (T, J, n)), or (T,) (weights (T, n))
        when the inputs are one-dimensional.
        """
        vel = np.asarray(velocity, dtype=np.float64)
        tau = np.asarray(torque, dtype=np.float64)
        flat = vel.ndim == 1
        if flat:
            vel = vel[:, None]
            tau = tau[:, None] if tau.ndim == 1 else tau
        self._check_block(vel, tau)
        out = self._run(vel, tau)
        if flat:
            out = tuple(a[:, 0] for a in out)
        return Estimate(*out)

    def _check_block(self, vel: FloatArray, tau: FloatArray) -> None:
        if vel.ndim != 2 or vel.shape != tau.shape:
            raise ValueError(
                f"velocity and torque: shapes must match, got {vel.shape} and {tau.shape}"
            )
        if vel.shape[1] != self.joints:
            raise ValueError(f"velocity: {vel.shape[1]} joints, the estimator has {self.joints}")

    def _run(self, vel: FloatArray, tau: FloatArray) -> tuple[np.ndarray, ...]:
        p = self._params
        if self._kernel_params[0] is not p:
            prm = [float(getattr(p, name)) for name in _KERNEL_PARAMS[1:]]
            robust = 1.0 if p.variant == "robust" else 0.0
            self._kernel_params = (p, np.array([robust, *prm], dtype=np.float64))
        T, J = vel.shape
        out_w = np.empty((T, J, p.order))
        out = np.empty((5, T, J))  # damping, torque_est, forgetting, error, std
        out_u = np.empty((T, J), dtype=np.bool_)
        self._finite, self.last_peak = _rls_block(
            vel if vel.flags.c_contiguous else np.ascontiguousarray(vel),
            tau if tau.flags.c_contiguous else np.ascontiguousarray(tau),
            self._w,
            self._P,
            self._sigma,
            self._last_v,
            self._band,
            self._torque,
            self._kernel_params[1],
            out,
            out_w,
            out_u,
        )
        return out[0], out[1], out_w, out[2], out[3], out[4], out_u
