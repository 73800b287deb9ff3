"""``uavtrack_env.world``: the batched World against hand computations and a second code path.

Oracles: the closed-form constant-velocity motion (docs/model.md §1.2) and the UAV point-mass
step (§1.1) computed by hand; a lone World seeded like env ``b`` of a batch (counter-based
streams: env ``b`` depends on its own seed only); one-step ``World.step`` against the
``action_repeat`` steps of ``World.act``; angles by ``arccos`` of the dot product.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uavtrack_env import scenarios
from uavtrack_env.team import TeamPicture
from uavtrack_env.world import (
    ENVS_PER_THREAD,
    StepModels,
    World,
    WorldState,
    auto_threads,
    pack_models,
    unpack_models,
)

DEG = math.pi / 180.0
STATE = ("uav_pos", "uav_heading", "uav_speed", "truth", "x", "P", "Y", "z", "detected", "t", "track_status")


def _actions(B: int, N: int, k: int, seeds) -> np.ndarray:
    """Decision ``k``'s actions, env ``b``'s depending only on its seed (so a lone env can replay them)."""
    return np.stack([np.random.default_rng([s, k]).uniform(-1.0, 1.0, (N, 2)) for s in seeds])[:B]


def _stepped(sc, seeds, decisions: int) -> World:
    """A World of ``len(seeds)`` envs seeded ``seeds``, after ``decisions`` decisions of :func:`_actions`."""
    w = World(sc, num_envs=len(seeds))
    w.reset(seeds=seeds)
    for k in range(decisions):
        w.act(_actions(len(seeds), sc.n_uavs, k, seeds))
    return w


# -- construction and shapes -------------------------------------------------------------------
@pytest.mark.parametrize(
    "name,N,n",
    [("paper-3uav", 3, 4), ("maneuver-2uav", 2, 6)],  # CV filter (x, vx, y, vy); Singer adds ax, ay
)
def test_state_shapes_follow_the_scenario(name, N, n):
    sc = scenarios.get(name, horizon=20.0)
    w = World(sc, num_envs=2)
    w.reset(seeds=[0, 1])
    assert (w.n_envs, w.n_uavs, w.motion_model.dim) == (2, N, n)
    shapes = {
        "uav_pos": (2, N, 2),
        "uav_heading": (2, N),
        "uav_speed": (2, N),
        "truth": (2, 6),
        "x": (2, n),
        "P": (2, n, n),
        "Y": (2, n, n),
        "z": (2, N, 2),
        "detected": (2, N),
        "t": (2,),
        "start_range": (2, N),
        "nis_window": (2, sc.track_nis_window, 2),
    }
    assert {k: getattr(w, k).shape for k in shapes} == shapes
    assert w.uav_states().shape == (2, N, 4) and w.truth_state().shape == (2, n)
    assert w.target_xy.shape == w.estimate_xy.shape == w.estimate_vel.shape == (2, 2)
    # the covariance and the information are inverses of each other (one is not a copy of the other)
    np.testing.assert_allclose(np.einsum("bij,bjk->bik", w.P, w.Y), np.broadcast_to(np.eye(n), (2, n, n)), atol=1e-6)


@pytest.mark.parametrize("num_envs", [0, -1, 1.5, True, "2"])
def test_bad_num_envs_is_refused_naming_it(num_envs):
    with pytest.raises(ValueError, match=f"num_envs must be a positive integer, got {num_envs!r}"):
        World(scenarios.get("paper-2uav", horizon=20.0), num_envs=num_envs)


@pytest.mark.parametrize("threads", [0, 2.0, False])
def test_bad_threads_is_refused_naming_it(threads):
    with pytest.raises(ValueError, match=f"threads must be a positive integer, got {threads!r}"):
        World(scenarios.get("paper-2uav", horizon=20.0), threads=threads)


# -- reset ----------------------------------------------------------------------------------
def test_reset_places_the_paper_start_by_hand():
    """Without jitter: the scenario's starts, heading and cruise speed; the truth at ``target_xy0``
    moving at ``target_speed`` along ``target_heading``; ``start_range`` the hand distance."""
    sc = scenarios.get("paper-2uav", horizon=20.0)
    w = World(sc)
    w.reset(seeds=[3])
    starts = np.asarray(scenarios.default_starts(2))
    np.testing.assert_array_equal(w.uav_pos[0], starts)
    np.testing.assert_array_equal(w.uav_heading[0], [45 * DEG] * 2)
    np.testing.assert_array_equal(w.uav_speed[0], [110.0, 110.0])
    vx, vy = 6.0 * math.cos(90 * DEG), 6.0 * math.sin(90 * DEG)
    np.testing.assert_allclose(w.truth[0], [80_000.0, vx, 0.0, 80_000.0, vy, 0.0], atol=1e-12)
    hand = [math.hypot(x - 80_000.0, y - 80_000.0) for x, y in starts]
    np.testing.assert_allclose(w.start_range[0], hand, rtol=1e-15)
    assert w.t[0] == 0 and w.started.all() and not w.truncated.any()


def test_start_range_is_the_jittered_start_distance():
    """With random starts ``start_range`` is the distance between each UAV's and the target's
    jittered start positions (the corridor's r_i(0), docs/model.md §4.4), per env."""
    w = World(scenarios.get("random-3uav", horizon=20.0), num_envs=3)
    w.reset(seeds=[1, 2, 3])
    for b in range(3):
        for i in range(3):
            dx, dy = w.uav_pos[b, i] - w.target_xy[b]
            assert w.start_range[b, i] == pytest.approx(math.hypot(dx, dy), rel=1e-14)
    assert len({tuple(w.target_xy[b]) for b in range(3)}) == 3  # the seeds did place them apart


def test_reset_seeds_replay_across_batch_sizes_bit_for_bit():
    """Env ``b`` of a batch is a lone env with env ``b``'s seed: after reset and every decision."""
    sc = scenarios.get("random-2uav", horizon=20.0, action_repeat=3, p_detect=0.8)
    seeds = [11, 12, 13]
    batch = World(sc, num_envs=3)
    batch.reset(seeds=seeds)
    lone = World(sc)
    lone.reset(seeds=[seeds[1]])
    for k in range(4):
        for name in STATE:
            np.testing.assert_array_equal(getattr(batch, name)[1], getattr(lone, name)[0], err_msg=f"{name} at {k}")
        r_batch = batch.act(_actions(3, 2, k, seeds))
        r_lone = lone.act(_actions(1, 2, k, seeds[1:]))
        assert r_batch[1] == r_lone[0]
    assert not np.array_equal(batch.truth[0], batch.truth[1])  # distinct seeds, distinct episodes


def test_reset_with_mask_starts_only_the_selected_envs():
    sc = scenarios.get("random-2uav", horizon=20.0)
    w = World(sc, num_envs=3)
    w.reset(seeds=[1, 2, 3])
    w.act(np.zeros((3, 2, 2)))
    kept = {k: getattr(w, k)[[0, 2]].copy() for k in STATE}
    w.reset(seeds=[7], mask=np.array([False, True, False]))
    for k, v in kept.items():
        np.testing.assert_array_equal(getattr(w, k)[[0, 2]], v, err_msg=k)
    fresh = World(sc)
    fresh.reset(seeds=[7])
    for k in STATE:
        np.testing.assert_array_equal(getattr(w, k)[1], getattr(fresh, k)[0], err_msg=k)
    assert list(w.t) == [1, 0, 1]


def test_reset_without_seeds_starts_a_new_episode_of_the_stream():
    """``reset()`` continues each env's stream with a new episode key: a different start than
    the seeded one, and the same one on every World seeded alike."""
    sc = scenarios.get("random-2uav", horizon=20.0)
    a, b = World(sc), World(sc)
    for w in (a, b):
        w.reset(seeds=[5])
    first = a.truth[0].copy()
    a.reset()
    b.reset()
    assert a.episode[0] == 1 and not np.array_equal(a.truth[0], first)
    np.testing.assert_array_equal(a.truth, b.truth)
    np.testing.assert_array_equal(a.uav_pos, b.uav_pos)


def test_reset_seed_count_must_match_the_envs():
    w = World(scenarios.get("paper-2uav", horizon=20.0), num_envs=3)
    with pytest.raises(ValueError, match="got 2 seeds for 3 envs"):
        w.reset(seeds=[1, 2])
    with pytest.raises(ValueError, match="got 3 seeds for 1 envs"):
        w.reset(seeds=[1, 2, 3], mask=np.array([True, False, False]))


# -- dynamics -------------------------------------------------------------------------------
def test_cv_truth_follows_the_closed_form():
    """A noise-free CV truth (q_cv = 0): ``p(t) = p0 + v0 t``, ``v(t) = v0``, no acceleration."""
    sc = scenarios.get("paper-2uav", horizon=20.0, q_cv=0.0, target_v0=(20.0, -5.0), dt=0.5)
    w = World(sc, num_envs=2)
    w.reset(seeds=[0, 1])
    for k in range(1, 9):
        w.step(np.zeros((2, 2)), np.zeros((2, 2)))
        t = k * sc.dt
        expect = [80_000.0 + 20.0 * t, 20.0, 0.0, 80_000.0 - 5.0 * t, -5.0, 0.0]
        np.testing.assert_allclose(w.truth, [expect, expect], rtol=1e-14, atol=1e-12)
        np.testing.assert_allclose(w.target_xy, [expect[::3]] * 2, rtol=1e-14)
    # the filter ordering of the same truth: CV is [x, vx, y, vy]
    np.testing.assert_allclose(w.truth_state()[0], [expect[0], expect[1], expect[3], expect[4]], rtol=1e-14)


def test_uav_step_is_the_point_mass_model_by_hand():
    """One step (docs/model.md §1.1): move along the old heading at the commanded speed, then
    turn by ``turn_frac * omega_max * dt``; commands outside [-1, 1] are clipped."""
    sc = scenarios.get("paper-2uav", horizon=20.0, dt=2.0)
    w = World(sc)
    w.reset(seeds=[0])
    p0, psi0 = w.uav_pos[0].copy(), w.uav_heading[0].copy()
    turn, speed = np.array([[0.5, -3.0]]), np.array([[1.0, -0.5]])
    w.step(turn, speed)
    v = np.array([130.0, 70.0 + 0.25 * 60.0])  # +1 -> v_max; -0.5 -> a quarter of the way up
    np.testing.assert_allclose(w.uav_speed[0], v, rtol=1e-15)
    np.testing.assert_allclose(w.uav_pos[0, :, 0], p0[:, 0] + 2.0 * v * np.cos(psi0), rtol=1e-14)
    np.testing.assert_allclose(w.uav_pos[0, :, 1], p0[:, 1] + 2.0 * v * np.sin(psi0), rtol=1e-14)
    np.testing.assert_allclose(w.uav_heading[0], psi0 + 2.0 * 3 * DEG * np.array([0.5, -1.0]), rtol=1e-14)


def test_act_repeats_the_decision_and_stops_at_the_horizon():
    """20 steps at ``action_repeat = 3``: decisions of 3 steps, the last of 2; ``truncated`` only
    at ``n_steps``; the returned reward is the sum of the steps' rewards (``World.step`` one at a time)."""
    sc = scenarios.get("random-2uav", horizon=20.0, action_repeat=3)
    assert sc.n_steps == 20
    a, b = World(sc), World(sc)
    for w in (a, b):
        w.reset(seeds=[4])
    ts, seen = [], []
    for k in range(7):
        assert not a.truncated[0]
        u = _actions(1, 2, k, [4])
        total = a.act(u, on_substep=lambda w: seen.append(w.last_reward[0]))
        ts.append(int(a.t[0]))
        by_step = 0.0
        for _ in range(ts[-1] - (ts[-2] if k else 0)):
            by_step += b.step(u[..., 0], u[..., 1])[0]
        assert total[0] == pytest.approx(by_step, rel=1e-12, abs=1e-12)
    assert ts == [3, 6, 9, 12, 15, 18, 20] and a.truncated[0] and len(seen) == 20
    np.testing.assert_array_equal(a.uav_pos, b.uav_pos)
    np.testing.assert_array_equal(a.x, b.x)


def test_acting_or_stepping_at_the_horizon_is_refused_naming_the_env():
    sc = scenarios.get("paper-2uav", horizon=6.0, action_repeat=3)
    w = World(sc, num_envs=2)
    w.reset(seeds=[1, 2])
    u = np.zeros((2, 2, 2))
    w.act(u)
    w.act(u)
    assert (w.t == 6).all() and w.truncated.all()
    before = w.snapshot()
    for call in (lambda: w.act(u), lambda: w.step(np.zeros((2, 2)), np.zeros((2, 2)))):
        with pytest.raises(RuntimeError, match=r"env 0 of the World is at the horizon \(6 steps\): reset it"):
            call()
    for k, v in before.items():  # refused before anything moved
        np.testing.assert_array_equal(getattr(w, k), v, err_msg=k)
    w.reset(mask=np.array([True, False]))
    with pytest.raises(RuntimeError, match="env 1 of the World is at the horizon"):
        w.act(u)


@pytest.mark.parametrize("on_substep", [None, "record"])
def test_in_a_batch_reset_at_different_times_each_env_takes_its_own_repeat(on_substep):
    """Env 1 reset 2 steps after env 0: near the horizon env 0 stops there while env 1 takes its
    full ``action_repeat``; each env's numbers are those of a lone env flown alike."""
    sc = scenarios.get("random-2uav", horizon=10.0, action_repeat=3)
    w = World(sc, num_envs=2)
    w.reset(seeds=[5, 6])
    w.step(np.zeros((2, 2)), np.zeros((2, 2)))
    w.step(np.zeros((2, 2)), np.zeros((2, 2)))
    w.reset(seeds=[6], mask=np.array([False, True]))  # env 1 starts again: t = (2, 0)
    lone = [World(sc), World(sc)]
    lone[0].reset(seeds=[5])
    lone[1].reset(seeds=[6])
    for _ in range(2):
        lone[0].step(np.zeros((1, 2)), np.zeros((1, 2)))
    seen = []
    record = (lambda world: seen.append(world.t.copy())) if on_substep else None
    ts = []
    for k in range(3):  # env 0: 2 -> 5 -> 8 -> 10 (2 steps); env 1: 0 -> 3 -> 6 -> 9
        u = _actions(2, 2, k, [5, 6])
        total = w.act(u, on_substep=record)
        ts.append(w.t.tolist())
        for b in range(2):
            want = lone[b].act(u[b : b + 1])
            assert total[b] == want[0]
    assert ts == [[5, 3], [8, 6], [10, 9]]
    for k in STATE:
        for b in range(2):
            np.testing.assert_array_equal(getattr(w, k)[b], getattr(lone[b], k)[0], err_msg=k)
    if on_substep:
        assert [t.tolist() for t in seen[-3:]] == [[9, 7], [10, 8], [10, 9]]


def test_act_without_on_substep_equals_act_with_it():
    """The one-call path (all ``action_repeat`` steps in one kernel call) and the step-by-step path
    (``on_substep`` given) give the same state and reward."""
    sc = scenarios.get("random-2uav", horizon=20.0, action_repeat=4)
    a, b = World(sc, num_envs=2), World(sc, num_envs=2)
    for w in (a, b):
        w.reset(seeds=[8, 9])
    for k in range(3):
        u = _actions(2, 2, k, [8, 9])
        np.testing.assert_allclose(a.act(u), b.act(u, on_substep=lambda w: None), rtol=1e-12)
    for k in STATE:
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


def test_threads_give_the_same_numbers():
    sc = scenarios.get("random-2uav", horizon=20.0)
    one, two = World(sc, num_envs=4, threads=1), World(sc, num_envs=4, threads=2)
    for w in (one, two):
        w.reset(seeds=[1, 2, 3, 4])
    for k in range(3):
        u = _actions(4, 2, k, [1, 2, 3, 4])
        np.testing.assert_array_equal(one.act(u), two.act(u))
    for k in STATE:
        np.testing.assert_array_equal(getattr(one, k), getattr(two, k), err_msg=k)


def test_auto_threads_is_one_per_envs_per_thread_capped_by_numba(monkeypatch):
    """``threads=None``: 1 below two threads' share, else ``min(numba threads, B // ENVS_PER_THREAD)``."""
    import numba

    monkeypatch.setattr(numba, "get_num_threads", lambda: 4)
    E = ENVS_PER_THREAD
    sizes = (1, 2 * E - 1, 2 * E, 3 * E - 1, 3 * E, 4 * E, 100 * E)
    assert [auto_threads(B) for B in sizes] == [1, 1, 2, 2, 3, 4, 4]
    assert World(scenarios.get("paper-2uav", horizon=20.0), num_envs=3 * E, threads=None).threads == 3
    assert World(scenarios.get("paper-2uav", horizon=20.0), num_envs=3 * E, threads=1).threads == 1


# -- snapshots ------------------------------------------------------------------------------
def test_snapshot_and_restore_continue_identically():
    sc = scenarios.get("random-2uav", horizon=20.0, p_detect=0.7)
    w = _stepped(sc, [21, 22], 3)
    snap = w.snapshot()
    ahead = [w.act(_actions(2, 2, k, [21, 22])) for k in range(3, 6)]
    after = {k: getattr(w, k).copy() for k in STATE}
    other = World(sc, num_envs=2)
    other.restore(snap)
    again = [other.act(_actions(2, 2, k, [21, 22])) for k in range(3, 6)]
    np.testing.assert_array_equal(np.array(again), np.array(ahead))
    for k in STATE:
        np.testing.assert_array_equal(getattr(other, k), after[k], err_msg=k)
    # the snapshot holds copies: stepping on did not change it
    assert (snap["t"] == 3).all() and (w.t == 6).all()


def test_restore_refuses_a_snapshot_of_another_size():
    snap = World(scenarios.get("paper-2uav", horizon=20.0), num_envs=2).snapshot()
    with pytest.raises(ValueError, match=r"snapshot's uav_pos is float64\(2, 2, 2\), this World's float64\(3, 2, 2\)"):
        World(scenarios.get("paper-2uav", horizon=20.0), num_envs=3).restore(snap)


# -- views and the team picture ---------------------------------------------------------------
def test_team_picture_is_the_world_state_seen_by_the_team():
    w = _stepped(scenarios.get("random-3uav", horizon=20.0, dt=2.0), [30, 31], 3)
    team = w.team()
    assert isinstance(team, TeamPicture)
    i, j = w.motion_model.pos_idx
    vi, vj = w.motion_model.vel_idx
    assert (i, j, vi, vj) == (0, 2, 1, 3)  # CV: [x, vx, y, vy]
    np.testing.assert_array_equal(team.estimate, w.x)
    np.testing.assert_array_equal(team.estimate[:, [i, j]], w.estimate_xy)
    np.testing.assert_array_equal(team.estimate[:, [vi, vj]], w.estimate_vel)
    np.testing.assert_array_equal(team.covariance, w.P)
    np.testing.assert_array_equal(team.uav_states[..., :2], w.uav_pos)
    np.testing.assert_array_equal(team.uav_states[..., 2], w.uav_heading)
    np.testing.assert_array_equal(team.uav_states[..., 3], w.uav_speed)
    np.testing.assert_array_equal(team.time, [6.0, 6.0])  # 3 steps of dt = 2
    # delta: the angle at the *estimate* between UAVs i and j, here by arccos of the dot product
    d = w.uav_pos - w.estimate_xy[:, None, :]
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    hand = np.arccos(np.clip(np.einsum("bik,bjk->bij", u, u), -1.0, 1.0))
    np.testing.assert_allclose(team.delta, hand, atol=1e-7)
    # copies: changing the picture never changes the World
    team.estimate[:] = 0.0
    assert np.abs(w.x).max() > 1_000.0


def test_views_are_read_only_and_truth_state_is_a_copy():
    w = World(scenarios.get("paper-2uav", horizon=20.0))
    w.reset(seeds=[0])
    for view in (w.target_xy, w.estimate_xy, w.estimate_vel):
        with pytest.raises(ValueError, match="read-only"):
            view[0, 0] = 1.0
    ts = w.truth_state()
    ts[:] = 0.0
    assert w.truth[0, 0] == 80_000.0


# -- action checks ---------------------------------------------------------------------------
def test_stepping_before_reset_is_refused():
    w = World(scenarios.get("paper-2uav", horizon=20.0), num_envs=2)
    w.reset(seeds=[0], mask=np.array([True, False]))
    with pytest.raises(RuntimeError, match="env 1 of the World was never reset"):
        w.act(np.zeros((2, 2, 2)))


@pytest.mark.parametrize(
    "bad,match",
    [
        (np.zeros((2, 3, 2)), r"actions must have shape \(2, 2, 2\) = \(num_envs, n_uavs, 2\), got \(2, 3, 2\)"),
        (np.full((2, 2, 2), "a"), "actions must be a real numeric array of shape \\(2, 2, 2\\), got dtype <U1"),
    ],
)
def test_bad_action_shapes_and_types_are_refused(bad, match):
    w = World(scenarios.get("paper-2uav", horizon=20.0), num_envs=2)
    w.reset(seeds=[0, 1])
    with pytest.raises(ValueError, match=match):
        w.act(bad)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_actions_are_refused_naming_env_uav_and_value(value):
    w = World(scenarios.get("paper-2uav", horizon=20.0), num_envs=2)
    w.reset(seeds=[0, 1])
    before = w.uav_pos.copy()
    u = np.zeros((2, 2, 2))
    u[1, 0, 1] = value
    with pytest.raises(ValueError, match=rf"action for env 1, uav_0 must be finite, got \[0\.0, {value}\]"):
        w.act(u)
    with pytest.raises(ValueError, match="action for env 1, uav_0 must be finite"):
        w.step(u[..., 0], u[..., 1])
    np.testing.assert_array_equal(w.uav_pos, before)  # refused before any work
    assert (w.t == 0).all()


def test_integer_and_float32_actions_are_accepted_as_float64():
    sc = scenarios.get("paper-2uav", horizon=20.0)
    a, b = World(sc), World(sc)
    for w in (a, b):
        w.reset(seeds=[0])
    a.act(np.ones((1, 2, 2), dtype=np.int64))
    b.act(np.ones((1, 2, 2), dtype=np.float64))
    np.testing.assert_array_equal(a.uav_pos, b.uav_pos)


# -- the records the step kernel takes ---------------------------------------------------------
def test_the_world_owns_one_state_record_and_an_assigned_array_is_the_one_stepped():
    sc = scenarios.get("paper-2uav")
    a, b = World(sc, num_envs=2), World(sc, num_envs=2)
    for w in (a, b):
        w.reset(seeds=[3, 4])
    assert isinstance(a.state, WorldState)
    assert all(getattr(a, f) is arr for f, arr in zip(WorldState._fields, a.state))
    P = a.P.copy()
    a.P = P  # replaced in the record: the step updates this array now
    assert a.state.P is P
    for k in range(3):
        a.act(_actions(2, 2, k, [3, 4]))
        b.act(_actions(2, 2, k, [3, 4]))
    assert a.P is P and np.array_equal(P, b.P) and np.array_equal(a.x, b.x)
    status = a.track_status.copy()
    a.track_status = status  # the int64 view the team picture copies follows the new array
    assert np.shares_memory(a.status_columns, status) and a.team().track_age.tolist() == status["age"].tolist()


@pytest.mark.parametrize(
    "value",
    [np.zeros((2, 3, 3)), np.zeros((2, 4, 4), dtype=np.float32), np.zeros((2, 4, 8))[:, :, ::2], [[0.0]]],
    ids=["shape", "dtype", "strided", "list"],
)
def test_assigning_a_state_array_the_step_was_not_typed_for_is_refused_naming_it(value):
    w = World(scenarios.get("paper-2uav"), num_envs=2)
    before = w.P
    with pytest.raises(ValueError, match=r"World\.P must stay a writeable C-contiguous float64\(2, 4, 4\)"):
        w.P = value
    assert w.P is before and w.state.P is before


def test_step_models_travel_packed_and_come_back_field_for_field():
    g = np.random.default_rng(0)
    entry_points = [np.arange(r * c).reshape(r, c) + 100 * r for r, c in ((3, 2), (4, 2), (2, 2), (2, 6))]
    models = StepModels(
        F=g.normal(size=(6, 6)),
        Q=g.normal(size=(6, 6)),
        F_true=g.normal(size=(3, 3)),
        L_true=g.normal(size=(3, 3)),
        schedule=g.normal(size=(2, 4)),
        rewards=entry_points[0],
        truths=entry_points[1],
        reward_params=g.normal(size=2),
        truth_params=np.zeros(0),
        sensors=entry_points[2],
        sensor_funcs=entry_points[3],
        sensor_params=g.normal(size=3),
    )
    back = unpack_models(tuple(pack_models(models)))
    assert isinstance(back, StepModels)
    for name, want, got in zip(StepModels._fields, models, back):
        np.testing.assert_array_equal(got[:, : want.shape[1]] if want.ndim == 2 else got, want, err_msg=name)
    assert not back.rewards.flags.writeable  # entry points: a wrong address is a crash
    with pytest.raises(ValueError, match="StepModels.L_true"):
        pack_models(models._replace(L_true=np.zeros((2, 2))))
