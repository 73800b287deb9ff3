"""RHO's compiled objective (baselines/rho_objective.py) against the numpy implementation it replaced.

The oracle below is ``RecedingHorizon.path`` / ``objective`` as they stood before the objective
was compiled (commit 0b22c77), kept verbatim apart from building its constant matrices locally.
The compiled kernel sums in another order, so the two agree to rounding, not bit for bit.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from baselines.rho import RecedingHorizon
from uavtrack_env import scenarios
from uavtrack_env.models import kinematics
from uavtrack_env.team import TeamPicture
from uavtrack_env.world import World


# -- the oracle: the numpy implementation before the compiled one ------------------------------------
def _path_np(pol, u, pos0, psi0):
    us = np.repeat(u, pol.m, axis=-1)
    psi = psi0[..., None] + pol._aw * np.concatenate(
        [np.zeros(us.shape[:-1] + (1,)), np.cumsum(us[..., :-1], axis=-1)], axis=-1
    )
    steps = pol._dv * np.stack([np.cos(psi), np.sin(psi)], axis=-1)
    pts = pos0[..., None, :] + np.cumsum(steps, axis=-2)[..., pol.m - 1 :: pol.m, :]
    return pts, psi


def _objective_np(pol, u, ctx, grad=False):
    u = np.asarray(u, dtype=float)
    B, N, Np = u.shape
    F, FT, Q, o = pol._F, pol._F.T, pol._Q, pol.motion_model.order
    k = np.arange(Np * pol.m)[:, None]
    C = pol._aw * np.clip(k - pol.m * np.arange(Np)[None], 0, pol.m).astype(float)
    C_pt = pol._aw * pol.m * np.tril(np.ones((Np, Np)))
    pts, psi = _path_np(pol, u, ctx["pos0"], ctx["psi0"])
    d = ctx["target"][:, None] - pts
    s = np.einsum("...k,...k->...", d, d)
    se = np.maximum(s, pol._s0)
    b = pol._c / se
    h = (pol._a - b) / se
    J = (h[..., None, None] * d[..., :, None] * d[..., None, :]).sum(axis=1)
    J[..., 0, 0] += b.sum(axis=1)
    J[..., 1, 1] += b.sum(axis=1)
    I2 = np.eye(2)
    P = ctx["P0"]
    info = np.zeros(B)
    store = []
    for j in range(Np):
        M = F @ P @ FT + Q
        K = M[..., ::o]
        W = K[..., ::o, :]
        Jj = J[:, j]
        S = I2 + Jj @ W
        detS = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
        detW = W[:, 0, 0] * W[:, 1, 1] - W[:, 0, 1] * W[:, 1, 0]
        T = ((S[:, 0, 0] + S[:, 1, 1])[:, None, None] * I2 - S) @ Jj / detS[:, None, None]
        KT = K @ T
        P = M - KT @ np.swapaxes(K, -1, -2)
        info += np.log(detS / detW)
        store.append((KT, P))
    psi_pt = psi[..., pol.m - 1 :: pol.m] + pol._aw * u
    ch, sh = np.cos(psi_pt), np.sin(psi_pt)
    rho = np.sqrt(se)
    cb = (ch * d[..., 0] + sh * d[..., 1]) / rho
    opening = np.maximum(pol.closing_cos - cb, 0.0)
    pen = pol.closing_weight * (opening**2).sum(axis=(1, 2))
    f = info - pen
    if not grad:
        return f, None

    def add_direct(Pbar, Pj):
        V = Pj[..., ::o, ::o]
        detV = V[:, 0, 0] * V[:, 1, 1] - V[:, 0, 1] * V[:, 1, 0]
        Pbar[..., ::o, ::o] -= ((V[:, 0, 0] + V[:, 1, 1])[:, None, None] * I2 - V) / detV[:, None, None]
        return Pbar

    Jbar = np.empty((B, Np, 2, 2))
    Pbar = add_direct(np.zeros_like(P), store[-1][1])
    eye = np.broadcast_to(np.eye(P.shape[-1]), P.shape)
    for j in range(Np - 1, -1, -1):
        KT, Pj = store[j]
        PE = Pj[..., ::o]
        Jbar[:, j] = -np.swapaxes(PE, -1, -2) @ Pbar @ PE
        if j > 0:
            A = eye.copy()
            A[..., ::o] -= KT
            Pbar = add_direct(FT @ (np.swapaxes(A, -1, -2) @ Pbar @ A) @ F, store[j - 1][1])
    Jbar = 0.5 * (Jbar + np.swapaxes(Jbar, -1, -2))
    Jb = Jbar[:, None]
    tr = Jb[..., 0, 0] + Jb[..., 1, 1]
    Jd = (Jb @ d[..., None])[..., 0]
    q = np.einsum("...k,...k->...", d, Jd)
    dg_dse = (-(pol._c * tr + pol._a * q) / se**2 + 2.0 * pol._c * q / se**3) * (s > pol._s0)
    gp = -2.0 * (dg_dse[..., None] * d + h[..., None] * Jd)
    dcb = 2.0 * pol.closing_weight * opening
    dpsi_pt = dcb * (ch * d[..., 1] - sh * d[..., 0]) / rho
    gp -= dcb[..., None] * (np.stack([ch, sh], axis=-1) / rho[..., None] - (cb * (s > pol._s0) / rho**2)[..., None] * d)
    G = np.repeat(np.cumsum(gp[..., ::-1, :], axis=-2)[..., ::-1, :], pol.m, axis=-2)
    w = pol._dv * (G[..., 1] * np.cos(psi) - G[..., 0] * np.sin(psi))
    return f, w @ C + dpsi_pt @ C_pt


# -- helpers ------------------------------------------------------------------------------------------
def _setup(name, B, steps, **params):
    sc = scenarios.get(name)
    w = World(sc, num_envs=B)
    w.reset(seeds=list(range(B)))
    for _ in range(steps):
        w.act(np.zeros((B, sc.n_uavs, 2)))
    pol = RecedingHorizon(sc, w.motion_model, **params)
    return pol, pol.context(TeamPicture.of(w))


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


# -- the tests ----------------------------------------------------------------------------------------
def _extended(pol, ctx):
    """The policy's constants and a context in long double, for the oracle in extended precision."""
    ext = copy.copy(pol)
    ext._F, ext._Q = pol._F.astype(np.longdouble), pol._Q.astype(np.longdouble)
    for k in ("_a", "_c", "_s0", "_aw", "_dv"):
        setattr(ext, k, np.longdouble(getattr(pol, k)))
    return ext, {k: v.astype(np.longdouble) if isinstance(v, np.ndarray) else v for k, v in ctx.items()}


@pytest.mark.parametrize(
    "name,steps,params,g_tol",
    [
        ("paper-4uav", 60, {}, 1e-12),
        ("paper-2uav", 900, {}, 1e-12),  # within a few km: the cone and the 1/r^2 information are active
        ("paper-3uav", 300, {"horizon_steps": 5, "step_multiple": 7, "closing_cos": 0.0}, 1e-12),
        ("paper-2uav", 60, {"closing_weight": 0.0, "min_range": 5e4}, 1e-12),  # inside the clamp everywhere
        # the Singer model (n = 6): its reverse sweep loses ~5e-11 to rounding in either implementation
        ("maneuver-3uav", 60, {}, 3e-10),
    ],
)
def test_compiled_objective_and_gradient_equal_the_numpy_ones(name, steps, params, g_tol):
    pol, ctx = _setup(name, 3, steps, **params)
    rng = np.random.default_rng(11)
    extended = np.finfo(np.longdouble).eps < 1e-18  # x86's 80-bit (or quad) long double
    for _ in range(4):
        u = rng.uniform(-1.0, 1.0, (3, pol.scenario.n_uavs, pol.Np))
        f, g = pol.objective(u, ctx, grad=True)
        f_ref, g_ref = _objective_np(pol, u, ctx, grad=True)
        assert _rel(f, f_ref) < 1e-12, _rel(f, f_ref)
        assert _rel(g, g_ref) < g_tol, _rel(g, g_ref)
        if extended:
            # the compiled sums are as accurate as numpy's against the oracle in extended precision
            ext, ctx_x = _extended(pol, ctx)
            f_x, g_x = _objective_np(ext, u.astype(np.longdouble), ctx_x, grad=True)
            assert _rel(f, f_x) <= 4 * _rel(f_ref, f_x) + 1e-15
            assert _rel(g, g_x) <= 4 * _rel(g_ref, g_x) + 1e-14
        f2, none = pol.objective(u, ctx)
        assert none is None and np.array_equal(f2, f)
        pts, psi = pol.path(u, ctx["pos0"], ctx["psi0"])
        pts_ref, psi_ref = _path_np(pol, u, ctx["pos0"], ctx["psi0"])
        np.testing.assert_allclose(pts, pts_ref, rtol=1e-13, atol=0)
        np.testing.assert_allclose(psi, psi_ref, rtol=1e-13, atol=0)


def test_objective_refuses_a_plan_of_the_wrong_shape():
    pol, ctx = _setup("paper-2uav", 1, 0)
    with pytest.raises(ValueError, match=r"\(1, 2, 8\)"):
        pol.objective(np.zeros((1, 2, pol.Np - 1)), ctx)


def _rollout_np(pol, ctx, heading_cmd):
    # RecedingHorizon.rollout before the compiled segment: clip, then the numpy path of one segment
    pos, psi = ctx["pos0"].copy(), ctx["psi0"].copy()
    tgt0 = ctx["x0"][:, pol._pi]
    u = np.zeros(psi.shape + (pol.Np,))
    for j in range(pol.Np):
        tgt = tgt0 if j == 0 else ctx["target"][:, j - 1]
        cmd = heading_cmd(pos, psi, tgt, j)
        u[..., j] = np.clip(kinematics.wrap_angle(cmd - psi) / (pol.m * pol._aw), -1.0, 1.0)
        p, ps = _path_np(pol, u[..., j : j + 1], pos, psi)
        pos = p[..., -1, :]
        psi = ps[..., -1] + pol._aw * u[..., j]
    return u


def test_rollouts_fly_the_segments_of_the_numpy_path():
    pol, ctx = _setup("paper-3uav", 2, 100)

    def pursue(pos, psi, tgt, j):
        return np.arctan2(tgt[:, None, 1] - pos[..., 1], tgt[:, None, 0] - pos[..., 0])

    def weave(pos, psi, tgt, j):
        return psi + 2.5 * (-1) ** j  # more than a segment's turn: saturates both ways

    for heading in (pursue, weave):
        u = pol.rollout(ctx, heading)
        np.testing.assert_allclose(u, _rollout_np(pol, ctx, heading), rtol=0, atol=1e-12)
    assert set(np.unique(u)) == {-1.0, 1.0}
    # np.clip's semantics: out-of-range fractions saturate, NaN passes through
    cmd = np.array([[2.0, -3.0, np.nan]])
    u, pos, psi = pol._fly(cmd, np.zeros((1, 3, 2)), np.zeros((1, 3)))
    np.testing.assert_array_equal(u, [[1.0, -1.0, np.nan]])
    assert np.isnan(pos[0, 2]).all() and np.isfinite(pos[0, :2]).all()


class _NumpyRHO(RecedingHorizon):
    """The planner as it stood before the compiled objective: the oracle objective, path and rollout segments."""

    def objective(self, u, ctx, grad=False, parts=None):
        return _objective_np(self, u, ctx, grad)

    def path(self, u, pos0, psi0):
        return _path_np(self, u, pos0, psi0)

    def _fly(self, cmd, pos, psi):
        u = np.clip(cmd, -1.0, 1.0)
        p, ps = _path_np(self, u[..., None], pos, psi)
        return u, p[..., -1, :], ps[..., -1] + self._aw * u


@pytest.mark.parametrize("name", ["paper-3uav", "maneuver-2uav"])
def test_solves_on_real_episodes_are_never_worse_than_the_numpy_planners(name):
    # planning problems as an episode meets them: the compiled planner flies the episode, and at
    # chosen steps both planners solve the same decision from the same state (warm starts,
    # latches, previous plan); the compiled solve may round differently, never end worse
    sc = scenarios.get(name)
    B = 3
    w = World(sc, num_envs=B)
    w.reset(seeds=[200_000 + i for i in range(B)])
    pol = RecedingHorizon(sc, w.motion_model)
    pol.reset(0)
    gaps = []
    for step in range(301):
        team = TeamPicture.of(w)
        if step in (0, 1, 2, 40, 150, 300):
            new, old = copy.deepcopy(pol), copy.deepcopy(pol)
            old.__class__ = _NumpyRHO
            new.decide(team, None)
            old.decide(team, None)
            assert new.last_solve["start"] == old.last_solve["start"]
            np.testing.assert_allclose(new.last_solve["f_start"], old.last_solve["f_start"], rtol=1e-10)
            gaps.append(new.last_solve["f"] - old.last_solve["f"])
        w.act(pol.decide(team, None))
    gaps = np.concatenate(gaps)
    assert gaps.size == 6 * B
    # tol: the solver stops once an iteration gains less than tol nats per env
    assert gaps.min() >= -pol.tol, gaps
