"""The observation and global-state tables (``uavtrack_env.observations`` docstring), entry by entry.

The oracle is plain Python written from the tables alone: ``math`` on the World's public
arrays (``uav_pos``, ``uav_heading``, ``uav_speed``, ``estimate_xy``, ``estimate_vel``,
``info_logdet``, ``t``, ``detected``, ``scenario``), one UAV and one entry at a time. It
takes the line of sight from the offset itself (no trigonometry) where the kernel uses
``cos``/``sin`` of the bearing, and the uncertainty from ``log det P_pos``. Every entry of
every UAV's observation is compared, in the default and the padded layout, on fresh and
stepped Worlds and on states placed where each clipped entry clips.

Tolerance: the kernel works in float64 and rounds to float32 once, so an entry in [-1, 1]
is within half a float32 ulp (3e-8) of its float64 value; the oracle's float64 rounding
differs from the kernel's by a few float64 ulps, which may at worst flip that rounding.
``ATOL = 1e-7`` covers both and nothing more (here every entry agrees exactly after the
float32 rounding). Entries that must be exact (clipped ends, padding, masks) are compared
exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack_env import scenarios
from uavtrack_env.observations import global_state, obs_dim, observe, state_dim
from uavtrack_env.world import World

ATOL = 1e-7


def _clip(v: float, lo: float = -1.0, hi: float = 1.0) -> float:
    return lo if v < lo else hi if v > hi else v


def _speed_entry(v: float, sc) -> float:
    if sc.v_max == sc.v_min:
        return 0.0
    return _clip((v - sc.v_min) / (sc.v_max - sc.v_min) * 2.0 - 1.0)


def _uncertainty_entry(info_logdet: float) -> float:
    # log10(sqrt(sqrt(det P_pos)) / 1 m) / 4 with log det P_pos = -info_logdet
    log_det = -info_logdet
    return _clip(log_det / 4.0 / math.log(10.0) / 4.0)


def _geometry(world, b: int, j: int):
    """Offset target -> UAV j, its range and the bearing phi of UAV j seen from the estimate."""
    ex, ey = (float(v) for v in world.estimate_xy[b])
    dx, dy = float(world.uav_pos[b, j, 0]) - ex, float(world.uav_pos[b, j, 1]) - ey
    return dx, dy, math.sqrt(dx * dx + dy * dy), math.atan2(dy, dx)


def reference_observation(world, b: int, i: int, max_partners: int | None = None) -> list[tuple[str, float]]:
    """UAV ``i`` of env ``b``: ``(entry name, value)`` for every index of the table, in order."""
    sc, N = world.scenario, world.n_uavs
    dx, dy, r, phi = _geometry(world, b, i)
    psi, v = float(world.uav_heading[b, i]), float(world.uav_speed[b, i])
    theta = phi + math.pi  # the LOS: the estimate seen from the UAV
    beta = psi - theta
    ux, uy = -dx / r, -dy / r  # unit LOS vector, UAV -> estimate
    evx, evy = (float(c) for c in world.estimate_vel[b])
    rvx, rvy = evx - v * math.cos(psi), evy - v * math.sin(psi)  # target velocity relative to the UAV
    out = [
        ("own speed", _speed_entry(v, sc)),
        ("sin beta", math.sin(beta)),
        ("cos beta", math.cos(beta)),
        ("range", _clip(math.log10(max(r, 1.0) / 1000.0) / 3.0)),
        ("radial velocity", _clip((rvx * ux + rvy * uy) / (2.0 * sc.v_max))),
        ("cross-LOS velocity", _clip((-rvx * uy + rvy * ux) / (2.0 * sc.v_max))),
        ("uncertainty", _uncertainty_entry(float(world.info_logdet[b]))),
        ("time fraction", _clip(int(world.t[b]) / sc.n_steps)),
    ]
    slots = N - 1 if max_partners is None else max_partners
    for k in range(slots):
        if k < N - 1:
            j = (i + 1 + k) % N
            _, _, rj, phij = _geometry(world, b, j)
            sep = phij - phi
            ratio = _clip(math.log(max(rj, 1.0) / max(r, 1.0)) / 5.0)
            out += [
                (f"partner {k} sin", math.sin(sep)),
                (f"partner {k} cos", math.cos(sep)),
                (f"partner {k} ratio", ratio),
            ]
        else:
            out += [(f"slot {k} empty sin", 0.0), (f"slot {k} empty cos", 0.0), (f"slot {k} empty ratio", 0.0)]
    if max_partners is not None:
        out += [(f"mask {k}", 1.0 if k < N - 1 else 0.0) for k in range(max_partners)]
    return out


def reference_state(world, b: int) -> list[tuple[str, float]]:
    """The global state of env ``b``, entry by entry (table in the module docstring)."""
    sc, N = world.scenario, world.n_uavs
    ex, ey = (float(v) for v in world.estimate_xy[b])
    out = []
    for j in range(N):
        psi = float(world.uav_heading[b, j])
        out += [
            (f"uav {j} x", _clip((float(world.uav_pos[b, j, 0]) - ex) / 200_000.0)),
            (f"uav {j} y", _clip((float(world.uav_pos[b, j, 1]) - ey) / 200_000.0)),
            (f"uav {j} sin heading", math.sin(psi)),
            (f"uav {j} cos heading", math.cos(psi)),
            (f"uav {j} speed", _speed_entry(float(world.uav_speed[b, j]), sc)),
        ]
    evx, evy = (float(c) for c in world.estimate_vel[b])
    return out + [
        ("estimate vx", _clip(evx / sc.v_max)),
        ("estimate vy", _clip(evy / sc.v_max)),
        ("uncertainty", _uncertainty_entry(float(world.info_logdet[b]))),
        ("time fraction", _clip(int(world.t[b]) / sc.n_steps)),
        ("detecting", sum(bool(d) for d in world.detected[b]) / N),
    ]


def _assert_matches(obs: np.ndarray, world, max_partners: int | None) -> None:
    B, N = world.n_envs, world.n_uavs
    assert obs.shape == (B, N, obs_dim(N, max_partners)) and obs.dtype == np.float32
    wrong = []
    for b in range(B):
        for i in range(N):
            ref = reference_observation(world, b, i, max_partners)
            assert len(ref) == obs.shape[-1]  # the oracle names every entry
            for q, (name, want) in enumerate(ref):
                got = float(obs[b, i, q])
                exact = name.startswith(("mask", "slot")) or abs(want) == 1.0
                if (got != np.float32(want)) if exact else not abs(got - want) <= ATOL:
                    wrong.append(f"env {b} uav {i} [{q}] {name}: got {got!r}, want {want!r}")
    assert not wrong, "\n".join(wrong[:20])


def _assert_state_matches(state: np.ndarray, world) -> None:
    B, N = world.n_envs, world.n_uavs
    assert state.shape == (B, state_dim(N)) and state.dtype == np.float32
    wrong = []
    for b in range(B):
        ref = reference_state(world, b)
        assert len(ref) == state.shape[-1]
        for q, (name, want) in enumerate(ref):
            got = float(state[b, q])
            if (got != np.float32(want)) if abs(want) == 1.0 else not abs(got - want) <= ATOL:
                wrong.append(f"env {b} [{q}] {name}: got {got!r}, want {want!r}")
    assert not wrong, "\n".join(wrong[:20])


def _world(name: str, B: int = 3, steps: int = 0, seed: int = 0, **overrides) -> World:
    w = World(scenarios.get(name, **overrides), B)
    w.reset(seeds=[seed + 10 * b for b in range(B)])
    act = np.random.default_rng(seed)
    for _ in range(steps):
        w.act(act.uniform(-1, 1, (B, w.n_uavs, 2)))
    return w


CASES = [
    ("paper-2uav", {}),
    ("random-3uav", {}),
    ("maneuver-4uav", {"filter_model": "singer", "target_truth": "singer"}),  # third-order state: other indices
    ("paper-3uav", {"v_min": 100.0, "v_max": 100.0, "v_cruise": 100.0}),  # a fixed speed: entry 0 is 0
]


@pytest.mark.parametrize("name,over", CASES)
@pytest.mark.parametrize("steps,seed", [(0, 1), (9, 2), (40, 3)])
def test_every_entry_matches_the_table(name, over, steps, seed):
    w = _world(name, steps=steps, seed=seed, horizon=200, **over)
    N = w.n_uavs
    _assert_matches(observe(w), w, None)
    for K in (N - 1, N + 2):
        _assert_matches(observe(w, max_partners=K), w, K)
    _assert_state_matches(global_state(w), w)
    # the uncertainty entry reads det P_pos through info_logdet: the two agree on a live World
    i, j = w.motion_model.pos_idx
    log_det = np.array([math.log(np.linalg.det(w.P[b][np.ix_([i, j], [i, j])])) for b in range(w.n_envs)])
    np.testing.assert_allclose(-w.info_logdet, log_det, rtol=1e-9, atol=1e-9)


def test_the_scenario_field_chooses_the_padded_layout():
    w = _world("random-3uav", steps=5, seed=4, max_partners=4)
    _assert_matches(observe(w), w, 4)
    np.testing.assert_array_equal(observe(w), observe(w, max_partners=4))


def test_one_uav_has_no_partner_entries():
    w = _world("paper-2uav", steps=6, seed=5, n_uavs=1, uav_starts=((0.0, 0.0),))
    _assert_matches(observe(w), w, None)
    _assert_matches(observe(w, max_partners=2), w, 2)


def test_clipped_entries_hit_their_ends():
    w = _world("random-3uav", steps=12, seed=6, horizon=100)
    sc = w.scenario
    m = w.motion_model
    est = w.estimate_xy.copy()
    # env 0: UAV 0 5000 km out, UAV 1 half a metre from the estimate (below the 1 m floor),
    # speeds beyond both ends, a target velocity no UAV can match, a nearly exact estimate
    w.uav_pos[0, 0] = est[0] + [5.0e6, -1.0e3]
    w.uav_pos[0, 1] = est[0] + [0.3, -0.4]
    w.uav_speed[0, 0], w.uav_speed[0, 1] = sc.v_max + 50.0, sc.v_min - 30.0
    w.x[0, m.vel_idx[0]], w.x[0, m.vel_idx[1]] = 4.0e3, -4.0e3
    w.info_logdet[0] = 1000.0
    w.t[0] = sc.n_steps  # the last step: exactly 1 without a clip
    # env 1: a hopeless estimate, a time past the horizon, the UAVs 500 km apart in range
    w.info_logdet[1] = -1000.0
    w.t[1] = 3 * sc.n_steps
    w.uav_pos[1, 2] = w.estimate_xy[1] + [0.0, 6.0e5]
    w.uav_pos[1, 0] = w.estimate_xy[1] + [2.0, 0.0]
    # env 2: two UAVs within metres of the estimate, where the 1 m floor of the ratios shows
    w.uav_pos[2, 0] = w.estimate_xy[2] + [0.0, -0.5]
    w.uav_pos[2, 1] = w.estimate_xy[2] + [3.0, 0.0]
    obs = observe(w)
    _assert_matches(obs, w, None)
    _assert_matches(observe(w, max_partners=5), w, 5)
    _assert_state_matches(global_state(w), w)
    assert obs[0, 0, 0] == 1.0 and obs[0, 1, 0] == -1.0  # speed
    assert obs[0, 0, 3] == 1.0 and obs[0, 1, 3] == -1.0  # range
    assert np.abs(obs[0, :, 4:6]).max() == 1.0  # relative velocity, some component at its end
    assert (obs[0, :, 6] == -1.0).all() and (obs[1, :, 6] == 1.0).all()  # uncertainty
    assert (obs[0, :, 7] == 1.0).all() and (obs[1, :, 7] == 1.0).all()  # time
    # range ratios: UAV 1 (floored at 1 m) sees UAV 0 (5000 km) at the top end, and back
    partner = {(i, (i + 1 + k) % 3): 8 + 3 * k + 2 for i in range(3) for k in range(2)}
    assert obs[0, 1, partner[1, 0]] == 1.0 and obs[0, 0, partner[0, 1]] == -1.0
    assert obs[1, 0, partner[0, 2]] == 1.0 and obs[1, 2, partner[2, 0]] == -1.0
    assert abs(obs[2, 0, partner[0, 1]] - math.log(3.0) / 5.0) <= ATOL  # log(3 m / 1 m), not log(3 / 0.5)
    state = global_state(w)
    assert state[0, 0] == 1.0 and state[0, 4] == 1.0 and state[0, 9] == -1.0


def _compiled_sin_cos():
    from numba import njit

    @njit
    def sin_cos(x):
        s, c = np.empty_like(x), np.empty_like(x)
        for q in range(x.size):
            s[q], c[q] = np.sin(x[q]), np.cos(x[q])
        return s, c

    return sin_cos


def test_compiled_sin_is_odd_and_cos_even_to_the_bit():
    """observe computes sin, cos of each partner separation once per pair and mirrors them
    (sin(-d) = -sin(d), cos(-d) = cos(d)): that is exact only if the libm the kernels call is
    symmetric to the bit, checked here on separations across (-2 pi, 2 pi) and its edges."""
    sin_cos = _compiled_sin_cos()
    rng = np.random.default_rng(11)
    x = np.concatenate(
        [
            rng.uniform(-2 * np.pi, 2 * np.pi, 200_000),
            rng.uniform(-1e-3, 1e-3, 1000),
            np.array([0.0, np.pi, np.pi / 2, np.pi / 4, 3 * np.pi / 4, 2 * np.pi, 1e-300, 0.126, 0.855469, 2.426265]),
        ]
    )
    x = np.concatenate([x, np.nextafter(x, np.inf), np.nextafter(x, -np.inf)])
    s, c = sin_cos(x)
    s_neg, c_neg = sin_cos(-x)
    assert np.array_equal(s_neg, -s) and np.array_equal(c_neg, c)


@pytest.mark.parametrize("n_uavs", [2, 3, 5])
def test_partner_sin_cos_are_those_of_each_ordered_pair(n_uavs):
    """Each partner entry is exactly float32(sin(phi_j - phi_i)), float32(cos(...)) of the
    compiled libm on that ordered pair, with phi the kernels' own bearing: the per-pair sharing
    changes no bit (the oracle test above allows ATOL; this one does not)."""
    from uavtrack_env.models.fim import bearing_from_target_scalar

    sin_cos = _compiled_sin_cos()
    starts = tuple((3000.0 * math.cos(2.0 * k), 3000.0 * math.sin(2.0 * k) - 8000.0) for k in range(n_uavs))
    w = _world("random-3uav", B=4, steps=7, seed=n_uavs, n_uavs=n_uavs, uav_starts=starts)
    obs = observe(w)
    for b in range(w.n_envs):
        ex, ey = (float(v) for v in w.estimate_xy[b])
        phi = np.array([bearing_from_target_scalar(*w.uav_pos[b, i], ex, ey) for i in range(n_uavs)])
        for i in range(n_uavs):
            js = [(i + k) % n_uavs for k in range(1, n_uavs)]
            s, c = sin_cos(phi[js] - phi[i])
            np.testing.assert_array_equal(obs[b, i, 8::3][: n_uavs - 1], s.astype(np.float32))
            np.testing.assert_array_equal(obs[b, i, 9::3][: n_uavs - 1], c.astype(np.float32))
