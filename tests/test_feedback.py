"""Feedback guidance (docs/model.md §3.1): the paper's theorems, numerically, and its optimal geometries.

Lyapunov checks use a perfect picture (the team's estimate is the true, stationary target)
so that what is tested is the law, not the filter. Two forms:

* continuous time, at sampled states: ``V̇ = Σ_i ∂V/∂φ_i φ̇_i`` with ``φ̇_i = -v sin β_i / r_i``
  and ``β_i`` read from the policy's heading command, ``∂V/∂φ_i`` by finite differences of
  V written here from docs/model.md §3.1 (independently of ``baselines.feedback``);
* a discrete run through the simulator's integrator (``kinematics.step``) with
  ``omega_max = π rad/s``: with dt = 1 s any heading command is then reached in one step,
  so the run flies the law itself rather than the 3°/s turn-rate limit (which would leave
  the commanded heading unreached for tens of seconds and is not what the theorems are
  about). The integrator moves along the old heading and then turns, so the law is flown
  one step late; at ranges >= 5 km a bearing moves by at most v/r ≈ 0.02 rad per step and V
  still never increases beyond 1e-9.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import uavtrack_env as ue
from baselines import make_policy
from baselines.feedback import PAPER_GAINS, FeedbackGuidance, bearings_and_ranges, errors_general, lyapunov_rate
from uavtrack_env.fim import bearing_separations, geometry_residual, optimal_bearings
from uavtrack_env.models import kinematics
from uavtrack_env.models.kinematics import wrap_angle
from uavtrack_env.models.targets import cv_model
from uavtrack_env.team import TeamPicture

HALF_PI = np.pi / 2
DEG = np.pi / 180
STAGE_TOL = 5 * DEG  # the 3-UAV law's default switch tolerance


def _scenario(n, **kw):
    base = dict(n_uavs=n, target_xy0=(0.0, 0.0), target_speed=0.0, q_cv=0.0)
    base.update(kw)
    return ue.Scenario(**base)


def _policy(n, law="paper", **kw):
    # the theorems are about the heading law: UAV 2's stage-1 pacing is off unless asked for
    sc = _scenario(n, omega_max=np.pi)
    kw.setdefault("pace_gain", None)
    return FeedbackGuidance(sc, cv_model(sc.dt, 0.0), law=law, handover=False, **kw)


def _team(pos, heading, t=0.0):
    """Team picture with the exact target (origin, at rest) as the estimate."""
    B, N = pos.shape[:2]
    return TeamPicture.build(
        uav_states=np.concatenate([pos, heading[..., None], np.full((B, N, 1), 110.0)], axis=-1),
        estimate=np.zeros((B, 4)),
        covariance=np.tile(np.eye(4), (B, 1, 1)),
        delta=bearing_separations(pos, np.zeros((B, 2))),
        time=np.full(B, float(t)),
    )


def _place(phi, r):
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)


# -- V written from docs/model.md §3.1, independently of the implementation -------------------
def v_two(phi):
    d = np.abs(wrap_angle(phi[:, 1] - phi[:, 0]))
    return 0.5 * (HALF_PI - d) ** 2


def v_three(phi, stage2):
    d = np.abs(wrap_angle(phi[:, :, None] - phi[:, None, :]))  # UAV 2 lies between 1 and 3
    v1 = 0.5 * (HALF_PI - d[:, 0, 2]) ** 2
    v2 = 0.5 * ((np.pi / 3 - d[:, 0, 1]) ** 2 + (np.pi / 3 - d[:, 1, 2]) ** 2)
    return np.where(stage2, v2, v1)


def v_four(phi):
    z = np.exp(1j * phi)
    gap = np.abs(np.angle((z[:, 1] + z[:, 3]) / (z[:, 0] + z[:, 2])))  # between the pair means
    d13 = np.abs(wrap_angle(phi[:, 2] - phi[:, 0]))
    d24 = np.abs(wrap_angle(phi[:, 3] - phi[:, 1]))
    return 0.5 * (d13**2 + d24**2 + (HALF_PI - gap) ** 2)


def v_general(phi, layout):
    # bearings lie within a half circle here: unwrap about the first, centre at their mean
    u = phi[:, :1] + wrap_angle(phi - phi[:, :1])
    centre = u.mean(axis=1, keepdims=True)
    n = phi.shape[1]
    slots = np.sort(optimal_bearings(n, layout, 0.0)) if n > 1 else np.zeros(1)
    order = np.argsort(u, axis=1)
    target = np.empty_like(u)
    np.put_along_axis(target, order, centre + slots[None, :], axis=1)
    return 0.5 * ((target - u) ** 2).sum(axis=1)


def _sample(case, B, rng):
    """Random bearings ``(B, N)`` away from the kinks of V, and the matching V function."""
    law, n, layout = case
    if law == "paper" and n == 2:
        d = rng.uniform(0.03, np.pi - 0.03, B) * rng.choice([-1, 1], B)
        a = rng.uniform(-np.pi, np.pi, B)
        return np.stack([a, a + d], 1), lambda p: v_two(p)
    if law == "paper" and n == 3:
        d13 = rng.uniform(0.05, 0.95 * np.pi, B)
        a = rng.uniform(-np.pi, np.pi, B)
        f = rng.uniform(0.05, 0.95, B)
        sgn = rng.choice([-1, 1], B)
        phi = np.stack([a, a + sgn * f * d13, a + sgn * d13], 1)
        stage2 = np.abs(wrap_angle(phi[:, 2] - phi[:, 0])) >= HALF_PI - STAGE_TOL
        # keep clear of the stage switch, where V changes definition
        keep = np.abs(np.abs(wrap_angle(phi[:, 2] - phi[:, 0])) - (HALF_PI - STAGE_TOL)) > 0.01
        return phi[keep], lambda p, s=stage2[keep]: v_three(p, s)
    if law == "paper" and n == 4:
        phi = rng.uniform(-np.pi, np.pi, (B, 4))
        z = np.exp(1j * phi)
        gap = np.abs(np.angle((z[:, 1] + z[:, 3]) / (z[:, 0] + z[:, 2])))
        d13 = np.abs(wrap_angle(phi[:, 2] - phi[:, 0]))
        d24 = np.abs(wrap_angle(phi[:, 3] - phi[:, 1]))
        keep = (gap > 0.02) & (gap < np.pi - 0.02) & (d13 < np.pi - 0.02) & (d24 < np.pi - 0.02)
        return phi[keep], v_four
    phi = rng.uniform(-np.pi, np.pi, (B, 1)) + rng.uniform(0, 150 * DEG, (B, n))
    return phi, lambda p: v_general(p, layout)


CASES = (
    [("paper", 2, "fan"), ("paper", 3, "fan"), ("paper", 4, "fan")]
    + [("general", n, "fan") for n in range(2, 7)]
    + [("general", 4, "paired"), ("general", 6, "paired")]
)
IDS = [f"{law}-{n}{'-paired' if layout == 'paired' else ''}" for law, n, layout in CASES]


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_vdot_nonpositive_and_ranges_close_at_sampled_states(case):
    """Theorems 1-2 (and their 3-, 4-, N-UAV analogues) from the continuous-time formulas."""
    law, n, layout = case
    rng = np.random.default_rng(n * 7 + len(layout))
    pol = _policy(n, law, layout=layout)
    phi, vfun = _sample(case, 3000, rng)
    B = len(phi)
    r = rng.uniform(20_000, 100_000, (B, n))
    pos = _place(phi, r)
    team = _team(pos, np.zeros((B, n)))
    psi, speed = pol.guidance(team)
    theta = phi + np.pi
    beta = wrap_angle(psi - theta)
    phidot = -speed * np.sin(beta) / r
    # dV/dphi_i by central differences, moving UAV i along its circle about the target
    h = 1e-6
    grad = np.empty((B, n))
    for i in range(n):
        up, dn = phi.copy(), phi.copy()
        up[:, i] += h
        dn[:, i] -= h
        grad[:, i] = (vfun(up) - vfun(dn)) / (2 * h)
    vdot = (grad * phidot).sum(axis=1)
    V = vfun(phi)
    assert np.allclose(pol.lyapunov(team), V, atol=1e-9), "policy's V differs from the reference's"
    assert (vdot <= 1e-12).all(), f"V increases: max V-dot {vdot.max():.3g}"
    assert (vdot[V > 1e-6] < 0).all(), "V-dot must be strictly negative away from the optimum"
    _, x = pol.errors(phi)
    assert np.allclose(vdot, lyapunov_rate(x, pol.k, speed, r, pol.beta_max), rtol=1e-4, atol=1e-15)
    # Theorem 1: |beta_i| = k_i |x_i| < pi/2 closes the range, rdot = -v cos(beta) < 0
    closing = pol.k * np.abs(x) < HALF_PI
    rdot = -speed * np.cos(beta)
    assert closing.any() and (rdot[closing] < 0).all()


def test_two_uav_law_is_eq_21():
    """psi_1 = theta_1 + s k_1 e, psi_2 = theta_2 - s k_2 e, s = sign(wrap(phi_2 - phi_1))."""
    rng = np.random.default_rng(3)
    pol = _policy(2, k=(1.2, 1.55))  # below 1.6 beta_max = 0.8 pi never clips
    phi = rng.uniform(-np.pi, np.pi, (500, 2))
    pos = _place(phi, rng.uniform(20_000, 90_000, (500, 2)))
    psi, _ = pol.guidance(_team(pos, np.zeros((500, 2))))
    s = np.sign(wrap_angle(phi[:, 1] - phi[:, 0]))
    e = HALF_PI - np.abs(wrap_angle(phi[:, 1] - phi[:, 0]))
    theta = phi + np.pi
    assert np.allclose(wrap_angle(psi[:, 0] - (theta[:, 0] + s * 1.2 * e)), 0, atol=1e-12)
    assert np.allclose(wrap_angle(psi[:, 1] - (theta[:, 1] - s * 1.55 * e)), 0, atol=1e-12)


def _random_start(case, B, rng):
    law, n, layout = case
    if law == "paper" and n == 3:  # paper numbering: UAV 2 between UAVs 1 and 3
        a = rng.uniform(-np.pi, np.pi, (B, 1))
        phi = a + np.sort(rng.uniform(0, 170 * DEG, (B, 3)), axis=1)
    elif law == "paper":
        phi = rng.uniform(-np.pi, np.pi, (B, n))
    else:
        phi = rng.uniform(-np.pi, np.pi, (B, 1)) + rng.uniform(0, 150 * DEG, (B, n))
    return _place(phi, rng.uniform(45_000, 100_000, (B, n)))


def _run(pol, pos, steps, vfun=None):
    """Fly the policy with the simulator's integrator; returns V, ranges, |beta| commanded."""
    sc = pol.scenario
    B, n = pos.shape[:2]
    heading = pol.guidance(_team(pos, np.zeros((B, n))))[0]  # start on the commanded heading
    pol.reset()
    Vs, rs, kx, stages = [], [], [], []
    for t in range(steps):
        team = _team(pos, heading, t)
        phi, r = bearings_and_ranges(pos, np.zeros((B, 2)))
        if pol.law == "paper" and n == 3:
            stages.append(pol.stage2(team))
        Vs.append(pol.lyapunov(team) if vfun is None else vfun(phi, stages[-1] if stages else None))
        rs.append(r)
        kx.append(pol.k * np.abs(pol.errors(phi, stages[-1] if stages else None)[1]))
        a = pol.act_batch(team)
        pos, heading, _ = kinematics.step(
            pos, heading, a[..., 0], a[..., 1], dt=sc.dt, omega_max=sc.omega_max, v_min=sc.v_min, v_max=sc.v_max
        )
    st = np.array(stages) if stages else None
    return np.array(Vs), np.array(rs), np.array(kx), st


@pytest.mark.parametrize("case", CASES, ids=IDS)
def test_discrete_run_lyapunov_never_increases(case):
    """V is non-increasing step by step; ranges shrink while k_i |x_i| < pi/2 (Theorems 1-6)."""
    law, n, layout = case
    rng = np.random.default_rng(100 + n)
    pol = _policy(n, law, layout=layout)
    pos = _random_start(case, 48, rng)
    V, r, kx, stage = _run(pol, pos, 350)
    near = np.maximum.accumulate(r.min(axis=2) < 5_000, axis=0)  # ignore a trial once any UAV is close
    ok = ~(near[1:] | near[:-1])
    dV = np.diff(V, axis=0)
    if stage is not None:  # V changes definition once, at the stage switch
        ok &= stage[1:] == stage[:-1]
    assert ok.mean() > 0.9
    assert dV[ok].max() <= 1e-9, f"V increased by {dV[ok].max():.3g}"
    same = np.ones(V.shape[1], bool) if stage is None else (stage == stage[:1]).all(axis=0)
    assert (V[-1] < V[0] - 1e-3)[(V[0] > 1e-2) & same].all(), "V must fall"
    # the heading flown in step t is the command of step t-1: require k|x| < pi/2 there
    dr = np.diff(r, axis=0)[1:]
    close = (kx[:-2] < HALF_PI - 0.05) & ok[1:, :, None]
    assert close.any() and dr[close].max() <= 0.0


def test_theorem_1_small_gains_never_open_the_range():
    """2 UAVs, k_i < 1: k_i |e| <= k_i pi/2 < pi/2 always, so no range ever grows."""
    rng = np.random.default_rng(11)
    ks = rng.uniform(0.2, 0.95, 2)
    pol = _policy(2, k=tuple(ks))
    pos = _random_start(("paper", 2, "fan"), 64, rng)
    _, r, _, _ = _run(pol, pos, 300)
    assert r.min() > 5_000
    assert np.diff(r, axis=0).max() <= 0.0


def test_theorems_with_independent_V_in_a_discrete_run():
    """The discrete-run checks again with V from docs/model.md §3.1 (not the policy) for the paper laws."""
    rng = np.random.default_rng(5)
    for n, vfun in [(2, lambda p, s: v_two(p)), (3, v_three), (4, lambda p, s: v_four(p))]:
        pol = _policy(n)
        pos = _random_start(("paper", n, "fan"), 32, rng)
        V, r, _, stage = _run(pol, pos, 250, vfun)
        ok = (r.min(axis=2) > 5_000)[1:] & (r.min(axis=2) > 5_000)[:-1]
        if stage is not None:
            ok &= stage[1:] == stage[:-1]
        assert np.diff(V, axis=0)[ok].max() <= 1e-9


# -- reaching the optimal configuration -------------------------------------------------
def _line_starts(n, dist, spacing=3_000.0):
    """The paper's start shape (a line across the line of sight) ``dist`` from the target."""
    c = -np.array([1.0, 1.0]) / np.sqrt(2) * dist
    perp = np.array([1.0, -1.0]) / np.sqrt(2)
    return tuple(tuple(c + (i - (n - 1) / 2) * spacing * perp) for i in range(n))


def _world_run(n, steps, law="auto", layout="fan", handover=True, stop_range=None, dist=25_000.0, B=2):
    sc = _scenario(
        n, uav_starts=_line_starts(n, dist), horizon=float(steps), uav_heading0=np.pi / 4, start_jitter_xy=1_000.0
    )
    w = ue.World(sc, B)
    w.reset(seeds=list(range(B)))
    pol = FeedbackGuidance(sc, w.motion_model, law=law, layout=layout, handover=handover)
    pol.reset(0)
    for _ in range(sc.n_steps):
        if stop_range is not None and np.linalg.norm(w.uav_pos - w.target_xy[:, None], axis=-1).min() < stop_range:
            break
        w.act(pol.act_batch(w.team()))
    return w, pol


def _check_optimal(n, law, layout, w):
    d = bearing_separations(w.uav_pos, w.target_xy) / DEG
    phi, _ = bearings_and_ranges(w.uav_pos, w.target_xy)
    if law != "general":
        want = {
            2: [(0, 1, 90)],
            3: [(0, 1, 60), (0, 2, 120), (1, 2, 60)],
            4: [(0, 1, 90), (0, 2, 0), (1, 3, 0), (0, 3, 90), (1, 2, 90)],
        }[n]
        for i, j, ang in want:
            assert np.abs(d[:, i, j] - ang).max() < 2.0, f"delta_{i + 1}{j + 1} = {d[:, i, j]} deg, want {ang}"
    # |sum exp(2j phi)| / N <= 0.035 is within ~2 deg of an equal-range optimum
    assert geometry_residual(phi).max() < 0.035
    if law == "general":
        e, _ = errors_general(phi, layout)
        assert np.abs(e).max() < 2 * DEG


GEOMETRY = [
    (2, "paper", "fan"),
    (3, "paper", "fan"),
    (4, "paper", "fan"),
    (2, "general", "fan"),
    (3, "general", "fan"),
    (4, "general", "fan"),
    (5, "general", "fan"),
    (6, "general", "fan"),
    (4, "general", "paired"),
]


@pytest.mark.parametrize("n,law,layout", GEOMETRY, ids=[f"{law}-{n}-{lay}" for n, law, lay in GEOMETRY])
def test_reaches_optimal_geometry_on_a_long_horizon(n, law, layout):
    """From the paper's tight line 25 km out (3°/s turns, real filter), each law forms its optimum.

    Why this setting: at 110 m/s a bearing moves at most v/r, and what the law achieves is
    set by the range ratio flown (ė ∝ e/r), not the starting range. From a tight line the
    UAV with the smallest slot error flies straight in and would reach the target before
    the others spread; with the hand-over (the default) it waits on the 20 km orbit, where
    the law's own error keeps steering through speed (V̇ = -k_v |x|²), so given time every
    law reaches its configuration (within 1.5° by ~1150 s at the latest; checked at 1600 s).
    """
    w, _ = _world_run(n, 1600, law, layout)
    _check_optimal(n, law, layout, w)


@pytest.mark.parametrize("law,dist,stop", [("paper", 25_000.0, 5_000.0), ("general", 60_000.0, 3_000.0)])
def test_two_uav_law_forms_90_deg_without_handover(law, dist, stop):
    """The pure 2-UAV laws (no orbit) reach 90° ± 2° before the first UAV is within ``stop``.

    Near the optimum ė ≈ -(v k / r) e per UAV while ṙ ≈ -v, so e ∝ (r / r0)^(2k) for Eq. (21),
    where both UAVs act on the whole error, and ∝ (r / r0)^k for the general law, where
    each holds half of it: Eq. (21) needs a range ratio of ~5 (25 -> 5 km), the general law ~20.
    """
    w, _ = _world_run(2, 1500, law, handover=False, stop_range=stop, dist=dist)
    _check_optimal(2, law, "fan", w)


# -- hand-over, latches, parameters ----------------------------------------------------
def test_handover_flies_the_lgvf_orbit_and_latches():
    w, pol = _world_run(2, 600, dist=21_000.0, B=1)
    assert pol.handed.all()
    rho = np.linalg.norm(w.uav_pos - w.target_xy[:, None], axis=-1)
    assert np.abs(rho - 20_000).max() < 1_000
    pol.reset()
    assert pol.handed is None and pol.stage2_latch is None
    # a new episode (time 0) also starts the latches afresh, even without reset()
    team = replace(TeamPicture.of(w), time=np.zeros(1))
    team.uav_states[..., :2] = np.array(_line_starts(2, 90_000.0))[None]
    pol.guidance(TeamPicture.of(w))
    pol.guidance(team)
    assert not pol.handed.any()
    # in a batch (VecEnv auto-reset) only the env at time 0 starts afresh
    both = team.take(np.array([0, 0]))
    far = both.uav_states.copy()
    both.uav_states[..., :2] = w.estimate_xy[:, None] + np.array([[15_000.0, 0.0], [0.0, 15_000.0]])
    both = replace(both, time=np.array([3.0, 3.0]))
    pol.guidance(both)  # both envs: both UAVs inside R0
    both = replace(both, uav_states=far, time=np.array([0.0, 5.0]))
    pol.guidance(both)
    assert pol.handed.tolist() == [[False, False], [True, True]]


def test_paper_gains_and_parameter_checks():
    sc = ue.scenarios.get("paper-3uav")
    env = ue.parallel_env("paper-3uav")
    pol = make_policy("feedback", env)
    assert pol.law == "paper" and np.allclose(pol.k, PAPER_GAINS[3])
    assert np.allclose(make_policy("feedback", ue.parallel_env("paper-4uav")).k, 1.6)
    assert np.allclose(make_policy("feedback", ue.parallel_env("paper-2uav"), k=(1.2, 1.3)).k, (1.2, 1.3))
    five = FeedbackGuidance(_scenario(5), cv_model(1.0, 0.0))
    assert five.law == "general" and np.allclose(five.k, 1.5)
    m = cv_model(1.0, 0.0)
    for bad in [
        dict(k=(1.0, 1.0)),
        dict(k=-1.0),
        dict(law="nope"),
        dict(beta_max=np.pi),
        dict(layout="paired", law="general"),
        dict(standoff=0.0),
    ]:
        with pytest.raises(ValueError):
            FeedbackGuidance(sc, m, **bad)
    with pytest.raises(ValueError):
        FeedbackGuidance(_scenario(5), m, law="paper")


# -- the paper's §5.2 comparison ---------------------------------------------------------
def _approach_errors(cls, sc, seeds, stop=None):
    """Squared position errors ``(T, M)`` until any UAV of any trial is within 1.1 R0 (or ``stop``)."""
    w = ue.World(sc, len(seeds))
    w.reset(seeds=list(seeds))
    pol = cls(sc, w.motion_model)
    pol.reset(0)
    err2 = []
    for t in range(sc.n_steps if stop is None else stop):
        if (np.linalg.norm(w.uav_pos - w.target_xy[:, None], axis=-1) < 1.1 * 20_000).any():
            break
        err2.append(((w.estimate_xy - w.target_xy) ** 2).sum(-1))
        w.act(pol.act_batch(w.team()))
    return np.array(err2)


def test_feedback_beats_lgvf_on_approach_position_rmse():
    """20 seeded trials of paper-2uav (one batched World of 20 envs per policy).

    Approach stage = from t = 0 until the first time any UAV of either policy, in any trial,
    comes within 1.1 R0 = 22 km of the target (LGVF meets its circle from outside, so R0
    itself is never crossed; LGVF arrives first, at ~1190 s, feedback at ~1400 s). Over that
    common window the time mean of the position RMSE ``sqrt(mean_m |p̂ - p|²)`` is ~32 % lower
    with feedback guidance (≈ 8.9 m against ≈ 13.0 m); the paper reports ~52 %.
    """
    from baselines.lgvf import LGVF

    sc = ue.scenarios.get("paper-2uav")
    seeds = range(100, 120)
    lg = _approach_errors(LGVF, sc, seeds)
    fb = _approach_errors(FeedbackGuidance, sc, seeds, stop=len(lg))
    T = min(len(lg), len(fb))
    assert T > 800
    rmse_fb = np.sqrt(fb[:T].mean(axis=1)).mean()
    rmse_lg = np.sqrt(lg[:T].mean(axis=1)).mean()
    assert rmse_fb < 0.8 * rmse_lg, (rmse_fb, rmse_lg)


def test_guidance_kernel_agrees_with_the_public_laws_and_rejects_bad_shapes():
    """guidance() (one compiled kernel) steers by errors() and heading_offsets() exactly."""
    from baselines.feedback import errors_four, errors_two, heading_offsets

    rng = np.random.default_rng(21)
    for n, law in [(2, "paper"), (3, "paper"), (4, "paper"), (5, "general")]:
        pol = _policy(n, law)
        phi = rng.uniform(-np.pi, np.pi, (40, n))
        team = _team(_place(phi, rng.uniform(25_000, 90_000, (40, n))), np.zeros((40, n)))
        phi, _ = bearings_and_ranges(team.uav_states, np.zeros((40, 2)))
        psi, _ = pol.guidance(team)
        _, x = pol.errors(phi, pol.stage2(team, phi) if n == 3 else None)
        assert np.allclose(psi, wrap_angle(phi + np.pi + heading_offsets(x, pol.k, pol.beta_max)), rtol=0, atol=1e-14)
        with pytest.raises(ValueError):
            pol.guidance(_team(np.zeros((1, n + 1, 2)) + 1e4, np.zeros((1, n + 1))))
    with pytest.raises(ValueError):
        errors_two(np.zeros((3, 4)))
    with pytest.raises(ValueError):
        errors_four(np.zeros(3))


def test_guidance_follows_an_attribute_set_after_the_first_decision():
    """The compiled decision steers with the policy's attributes as they are now: a gain or limit
    set between two decisions changes the second, exactly as a policy built with it would steer."""
    rng = np.random.default_rng(5)
    phi = rng.uniform(-np.pi, np.pi, (8, 3))
    team = _team(_place(phi, rng.uniform(25_000, 90_000, (8, 3))), np.zeros((8, 3)))
    pol = _policy(3, "paper")
    pol.guidance(team)
    pol.k, pol.beta_max = np.array([0.7, 0.8, 0.9]), 0.5
    pol.reset()
    fresh = _policy(3, "paper", k=(0.7, 0.8, 0.9), beta_max=0.5)
    for a, b in zip(pol.guidance(team), fresh.guidance(team)):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(pol.guidance(team)[0], _policy(3, "paper").guidance(team)[0])


# -- the 3-UAV law's switch and UAV 2's pacing -------------------------------------------
def test_pacing_moves_only_uav_2_in_stage_1_and_follows_its_rule():
    """Stage 1: UAVs 1 and 3 fly the same commands with or without pacing (so V̇ is unchanged:
    stage-1 V involves only them); UAV 2's closing speed ``v cos β2`` is the outer UAVs' mean
    closing speed minus ``pace_gain`` times its lead, within what [v_min, v_max] allows, and a
    heading offset (when it must close slower than v_min) turns it toward the bisector."""
    rng = np.random.default_rng(8)
    B = 400
    a = rng.uniform(-np.pi, np.pi, B)
    d13 = rng.uniform(5 * DEG, 80 * DEG, B)
    phi = np.stack([a, a + rng.uniform(0.1, 0.9, B) * d13, a + d13], 1)
    r = rng.uniform(30_000, 120_000, (B, 3))
    team = _team(_place(phi, r), np.zeros((B, 3)))
    paced, plain = _policy(3, pace_gain=0.01), _policy(3)
    assert not paced.stage2(team).any()
    (psi_p, v_p), (psi_0, v_0) = paced.guidance(team), plain.guidance(team)
    assert np.allclose(psi_p[:, [0, 2]], psi_0[:, [0, 2]]) and np.allclose(v_p[:, [0, 2]], 110.0)
    assert np.allclose(psi_0[:, 1], wrap_angle(phi[:, 1] + np.pi)) and np.allclose(v_0, 110.0)
    beta = wrap_angle(psi_p - (phi + np.pi))
    closing_outer = 110.0 * 0.5 * (np.cos(beta[:, 0]) + np.cos(beta[:, 2]))
    want = closing_outer - 0.01 * (0.5 * (r[:, 0] + r[:, 2]) - r[:, 1])
    closing2 = v_p[:, 1] * np.cos(beta[:, 1])
    assert np.allclose(closing2, np.clip(want, -70.0, 130.0), atol=1e-9)
    slow = want < 70.0
    assert slow.any() and (~slow).any() and np.allclose(v_p[slow, 1], 70.0)
    assert np.allclose(beta[~slow, 1], 0.0)
    # the offset moves UAV 2's bearing toward the bisector: phi-dot = -v sin(beta) / r
    mid = phi[:, 0] + 0.5 * wrap_angle(phi[:, 2] - phi[:, 0])
    turning = slow & (np.abs(beta[:, 1]) > 1e-6) & (np.abs(beta[:, 1]) < np.pi - 1e-6)
    assert turning.any()
    assert (np.sign(-np.sin(beta[turning, 1])) == np.sign(wrap_angle(mid - phi[:, 1]))[turning]).all()
    with pytest.raises(ValueError, match="pace_gain"):
        _policy(3, pace_gain=-1.0)
    with pytest.raises(ValueError, match="stage_aim"):
        _policy(3, stage_aim=2.0)


def _paper3_run(steps, seeds=(0, 1, 2, 3), **kw):
    sc = ue.scenarios.get("paper-3uav")
    w = ue.World(sc, len(seeds))
    w.reset(seeds=list(seeds))
    pol = FeedbackGuidance(sc, w.motion_model, **kw)
    pol.reset(0)
    lead, stage = [], []
    for _ in range(steps):
        w.act(pol.act_batch(w.team()))
        r = np.linalg.norm(w.uav_pos - w.target_xy[:, None], axis=-1)
        lead.append(0.5 * (r[:, 0] + r[:, 2]) - r[:, 1])
        stage.append(pol.stage2_latch)
    return np.array(lead), np.array(stage)


def test_three_uav_law_switches_in_finite_time_with_uav_2_paced():
    """paper-3uav, default starts, real filter: with the 5° switch tolerance every trial enters
    stage 2 by 1250 s, and in stage 1 the paced UAV 2 stays within 5 km (1 km on average) of the outer UAVs' mean
    range; unpaced it flies straight in and leads them by more than 10 km by 800 s."""
    lead, stage = _paper3_run(1250)
    assert stage[-1].all() and not stage[600].any()
    in1 = ~stage
    assert np.abs(lead[in1]).max() < 5_000 and np.abs(lead[in1]).mean() < 1_000
    lead0, _ = _paper3_run(800, pace_gain=None)
    assert lead0[-1].min() > 10_000
