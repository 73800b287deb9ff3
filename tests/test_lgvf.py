"""LGVF standoff tracking with phase keeping (docs/model.md §3.2)."""

from __future__ import annotations

import numpy as np
import pytest

import uavtrack_env as ue
from baselines import make_policy
from baselines.lgvf import LGVF, lgvf_field, lgvf_heading, phase_errors
from uavtrack_env.fim import bearing_separations
from uavtrack_env.team import TeamPicture

R0 = 20_000.0
DEG = np.pi / 180


def _spec_field(x, y, r0, vd):
    # docs/model.md §3.2 written out literally
    rho = np.hypot(x, y)
    c = -vd / (rho * (rho**2 + r0**2))
    return c * (x * (rho**2 - r0**2) + y * 2 * rho * r0), c * (y * (rho**2 - r0**2) - x * 2 * rho * r0)


def test_field_matches_spec_and_has_speed_vd():
    rng = np.random.default_rng(0)
    rel = rng.uniform(-120_000, 120_000, (64, 3, 2))
    v = lgvf_field(rel, R0, 110.0)
    vx, vy = _spec_field(rel[..., 0], rel[..., 1], R0, 110.0)
    assert v.shape == rel.shape
    assert np.allclose(v[..., 0], vx) and np.allclose(v[..., 1], vy)
    assert np.allclose(np.linalg.norm(v, axis=-1), 110.0)
    assert np.allclose(np.linalg.norm(lgvf_field(np.zeros((1, 2)), R0, 110.0), axis=-1), 110.0)  # finite at 0


def test_field_circulates_on_the_circle_and_points_in_from_afar():
    ang = np.linspace(-np.pi, np.pi, 37)
    on = R0 * np.stack([np.cos(ang), np.sin(ang)], -1)
    for d in (1, -1):
        v = lgvf_field(on, R0, 110.0, direction=d)
        assert np.allclose((v * on).sum(-1), 0, atol=1e-9)  # tangent
        assert (np.sign(on[:, 0] * v[:, 1] - on[:, 1] * v[:, 0]) == d).all()  # +1: counter-clockwise
    far = 1e7 * np.stack([np.cos(ang), np.sin(ang)], -1)
    radial = (lgvf_field(far, R0, 110.0) * far).sum(-1) / 1e7
    assert np.allclose(radial, -110.0, rtol=1e-3)
    inside = 0.3 * on
    assert ((lgvf_field(inside, R0, 110.0) * inside).sum(-1) > 0).all()  # inside: out toward R0


def test_moving_target_form_adds_the_estimated_velocity():
    rel = np.array([[[30_000.0, -5_000.0], [-8_000.0, 12_000.0]]])
    vt = np.array([[4.0, -6.0]])
    v = lgvf_field(rel, R0, 110.0) + vt[:, None]
    assert np.allclose(lgvf_heading(rel, vt, R0, 110.0), np.arctan2(v[..., 1], v[..., 0]))


def test_phase_errors():
    rng = np.random.default_rng(1)
    for n in (2, 3, 4, 5):
        sep = np.pi / 2 if n == 2 else 2 * np.pi / n
        base = rng.uniform(-np.pi, np.pi, (50, 1)) + sep * np.arange(n)
        perm = rng.permuted(np.tile(np.arange(n), (50, 1)), axis=1)
        phi = np.take_along_axis(base, perm, axis=1)  # numbering need not follow the phases
        assert np.allclose(phase_errors(phi), 0, atol=1e-12)
        noisy = phi + rng.normal(0, 0.3, phi.shape)
        assert np.allclose(phase_errors(noisy).sum(-1), 0, atol=1e-12)  # mean speed stays v_d
    # UAV 1 is 60° ahead of UAV 0, 30° short of π/2: the leader speeds up, the follower slows
    e = phase_errors(np.array([[0.0, 60 * DEG]]))
    assert np.allclose(e, [[-30 * DEG, 30 * DEG]])
    # 120° ahead: too far, the follower catches up
    assert np.allclose(phase_errors(np.array([[0.0, 120 * DEG]])), [[30 * DEG, -30 * DEG]])
    # clockwise orbits lead the other way
    assert np.allclose(phase_errors(np.array([[0.0, -60 * DEG]]), direction=-1), [[-30 * DEG, 30 * DEG]])
    # three UAVs bunched at 0, 10°, 20°: the front one speeds up, the back one slows down
    e = phase_errors(np.array([[10 * DEG, 0.0, 20 * DEG]]))
    assert e[0, 2] > 0 > e[0, 1] and np.isclose(e[0, 0], 0.0)


def test_speed_command_is_vd_plus_kv_r0_error_clipped():
    env = ue.parallel_env("paper-3uav")
    pol = make_policy("lgvf", env, k_v=0.002, gate=None)  # always-on phase keeping
    _, infos = env.reset(seed=0)
    team = TeamPicture.from_mapping({k: np.asarray(v)[None] for k, v in infos["uav_0"]["team"].items()})
    _, speed = pol.guidance(team)
    xy = team.uav_states[..., :2] - pol.estimate_xy(team)[:, None]
    e = phase_errors(np.arctan2(xy[..., 1], xy[..., 0]))
    assert np.allclose(speed, np.clip(110.0 + 0.002 * R0 * e, 70.0, 130.0))
    with pytest.raises(ValueError):
        LGVF(env.scenario, env.world.motion_model, standoff=-1.0)
    with pytest.raises(ValueError):
        LGVF(env.scenario, env.world.motion_model, direction=0)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="gate"):
            LGVF(env.scenario, env.world.motion_model, gate=bad)


def test_phase_keeping_acts_only_inside_the_gate():
    """Default gate 1.5 R0: outside it the speed is v_d whatever the phase error; inside it
    the always-on rule; ``gate=None`` applies the rule at any range."""
    env = ue.parallel_env("paper-2uav")
    gated, always = make_policy("lgvf", env), make_policy("lgvf", env, gate=None)
    assert gated.gate == 1.5 and np.isinf(always.gate)
    est = np.zeros((1, 4))
    # UAV 0 at 25 km (inside 30 km), UAV 1 at 40 km (outside), 10° apart: both far off π/2
    pos = np.array([[[25_000.0, 0.0], [40_000.0 * np.cos(0.17), 40_000.0 * np.sin(0.17)]]])
    team = TeamPicture.build(
        uav_states=np.concatenate([pos, np.zeros((1, 2, 1)), np.full((1, 2, 1), 110.0)], -1),
        estimate=est,
        covariance=np.eye(4)[None],
        delta=bearing_separations(pos, est[:, ::2]),
        time=np.array([10.0]),
    )
    e = phase_errors(np.arctan2(pos[..., 1], pos[..., 0]))
    rule = np.clip(110.0 + 0.005 * R0 * e, 70.0, 130.0)
    assert abs(e).min() > 0.3 and not np.allclose(rule, 110.0)
    _, v_gated = gated.guidance(team)
    _, v_always = always.guidance(team)
    assert np.allclose(v_always, rule)
    assert np.isclose(v_gated[0, 0], rule[0, 0]) and v_gated[0, 1] == 110.0
    # at the paper's starts (~113 km) the gated law flies both UAVs at v_d
    _, infos = env.reset(seed=0)
    team0 = TeamPicture.from_mapping({k: np.asarray(v)[None] for k, v in infos["uav_0"]["team"].items()})
    assert np.all(gated.guidance(team0)[1] == 110.0)
    assert not np.allclose(always.guidance(team0)[1], 110.0)


def _line_starts(n, dist, spacing=3_000.0):
    c = -np.array([1.0, 1.0]) / np.sqrt(2) * dist
    perp = np.array([1.0, -1.0]) / np.sqrt(2)
    return tuple(tuple(c + (i - (n - 1) / 2) * spacing * perp) for i in range(n))


@pytest.mark.parametrize("n", [2, 3, 4])
def test_converges_to_the_circle_and_holds_the_phase_separation(n):
    """Stationary target, starts 30 km out (jittered), real filter: after 2000 s every UAV is on
    the R0 circle and the phase gaps are π/2 (N = 2) or 2π/N (N >= 3), held for 200 s.

    The orbit settles ~165 m outside R0 (0.8 %): the simulator flies each step along the
    previous heading (docs/model.md §1.1's explicit Euler, one step of turn lag at 0.0055 rad/s), and
    the field's inward component balances that lag at (ρ - R0)/R0 ≈ 1.5 v dt / R0.
    """
    sc = ue.Scenario(
        n_uavs=n,
        uav_starts=_line_starts(n, 30_000.0),
        target_xy0=(0.0, 0.0),
        target_speed=0.0,
        q_cv=0.0,
        horizon=2200.0,
        uav_heading0=np.pi / 4,
        start_jitter_xy=3_000.0,
        start_jitter_heading=0.5,
    )
    w = ue.World(sc, 3)
    w.reset(seeds=[0, 1, 2])
    pol = LGVF(sc, w.motion_model)
    pol.reset(0)
    want = np.array([90.0, 270.0]) if n == 2 else np.full(n, 360.0 / n)
    for t in range(sc.n_steps):
        w.act(pol.act_batch(w.team()))
        if t >= sc.n_steps - 200:
            d = w.uav_pos - w.target_xy[:, None]
            rho = np.linalg.norm(d, axis=-1)
            assert np.abs(rho - R0).max() < 0.02 * R0
            ph = np.sort(np.mod(np.arctan2(d[..., 1], d[..., 0]), 2 * np.pi), axis=1) / DEG
            gaps = np.diff(np.concatenate([ph, ph[:, :1] + 360.0], axis=1), axis=1)
            if n == 2:
                gaps = np.sort(gaps, axis=1)
            assert np.abs(gaps - want).max() < 2.0, gaps


def test_moving_target_orbit_on_paper_2uav():
    """paper-2uav (6 m/s target, estimated velocity, default 3°/s turns): the UAVs settle on
    the moving R0 circle and keep π/2 ± 5° (the target's drift makes the gap breathe ±3°)."""
    sc = ue.scenarios.get("paper-2uav", horizon=2600.0)
    w = ue.World(sc, 2)
    w.reset(seeds=[3, 4])
    pol = LGVF(sc, w.motion_model)
    for t in range(sc.n_steps):
        w.act(pol.act_batch(w.team()))
        if t >= sc.n_steps - 200:
            d = w.uav_pos - w.target_xy[:, None]
            assert np.abs(np.linalg.norm(d, axis=-1) - R0).max() < 0.05 * R0
            gap = np.abs(
                np.angle(np.exp(1j * (np.arctan2(d[:, 1, 1], d[:, 1, 0]) - np.arctan2(d[:, 0, 1], d[:, 0, 0]))))
            )
            assert np.abs(gap / DEG - 90.0).max() < 5.0
    assert pol.median_latency_us() > 0
