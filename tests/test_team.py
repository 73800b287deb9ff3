"""The typed team picture: built from a World's public arrays, dict-style access kept for old code."""

from __future__ import annotations

from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest

import uavtrack_env as ue
from baselines import make_policy
from uavtrack_env.team import TeamPicture


def _world(name="paper-3uav", B=3, steps=30):
    w = ue.World(ue.scenarios.get(name), B)
    w.reset(seeds=list(range(B)))
    rng = np.random.default_rng(0)
    for _ in range(steps):
        w.act(rng.uniform(-1, 1, (B, w.n_uavs, 2)))
    return w


def test_picture_is_built_from_the_world_arrays():
    w = _world()
    p = TeamPicture.of(w)
    # oracle: the World's own arrays, read field by field
    np.testing.assert_array_equal(p.uav_states[..., :2], w.uav_pos)
    np.testing.assert_array_equal(p.uav_states[..., 2], w.uav_heading)
    np.testing.assert_array_equal(p.uav_states[..., 3], w.uav_speed)
    np.testing.assert_array_equal(p.estimate, w.x)
    np.testing.assert_array_equal(p.covariance, w.P)
    np.testing.assert_array_equal(p.time, w.t * w.scenario.dt)
    for name, col in [
        ("track_age", "age"),
        ("steps_since_detection", "since"),
        ("gated_scans", "gated"),
        ("track_reinits", "reinit"),
        ("iterated_updates", "iterated"),
    ]:
        np.testing.assert_array_equal(getattr(p, name), w.track_status[col])
    np.testing.assert_array_equal(p.track_consistent, w.track_status["inconsistent"] == 0)
    assert p.track_consistent.dtype == bool
    # delta: the angle at the estimated target between each pair of UAVs, from plain trigonometry
    ex, ey = w.estimate_xy[:, 0], w.estimate_xy[:, 1]
    phi = np.arctan2(w.uav_pos[..., 1] - ey[:, None], w.uav_pos[..., 0] - ex[:, None])
    d = np.abs(np.angle(np.exp(1j * (phi[:, :, None] - phi[:, None, :]))))
    np.testing.assert_allclose(p.delta, d, atol=1e-12)
    # copies: changing the picture never changes the World
    p.estimate[:] = 0.0
    p.covariance[:] = 0.0
    assert np.abs(w.x).sum() > 0 and np.abs(w.P).sum() > 0


def test_world_team_is_the_picture_and_dict_access_still_works():
    w = _world("maneuver-2uav", B=2)
    p = TeamPicture.of(w)
    team = w.team()
    assert isinstance(team, TeamPicture) and team is not p
    for k in TeamPicture.FIELDS:
        np.testing.assert_array_equal(getattr(team, k), getattr(p, k))
        assert getattr(team, k).dtype == getattr(p, k).dtype
    # the old dict's ways of reading: by key, membership, keys/items/get, dict(...) and iteration
    old = dict(p)
    assert list(old) == list(p.keys()) == list(p) == list(TeamPicture.FIELDS)
    assert [k for k, _ in p.items()] == list(old) and all(v is old[k] for k, v in p.items())
    for k in old:
        assert p[k] is getattr(p, k) is p.get(k) and k in p
    assert p.get("x") is None and p.get("x", 3) == 3
    with pytest.raises(KeyError):
        p["x"]
    with pytest.raises(KeyError):
        p[0]
    assert "x" not in p and 0 not in p
    with pytest.raises(FrozenInstanceError):
        p.time = np.zeros(2)
    assert TeamPicture.from_mapping(p) is p
    back = TeamPicture.from_mapping({**old, "extra": 1})
    assert isinstance(back, TeamPicture) and all(back[k] is old[k] for k in old)
    with pytest.raises(ValueError, match="'delta', 'time'"):
        TeamPicture.from_mapping({k: v for k, v in old.items() if k not in ("delta", "time")})
    with pytest.raises(ValueError, match="TeamPicture or a mapping"):
        TeamPicture.from_mapping([1, 2])


def test_take_env_and_build():
    w = _world("paper-2uav", B=4)
    p = TeamPicture.of(w)
    sub = p.take(np.array([3, 1]))
    for k in p.keys():
        np.testing.assert_array_equal(sub[k], np.asarray(p[k])[[3, 1]])
    one = p.env(2)
    assert isinstance(one, dict) and list(one) == list(p.keys())
    np.testing.assert_array_equal(one["uav_states"], p.uav_states[2])
    assert one["time"] == p.time[2]
    made = TeamPicture.build(p.uav_states, p.estimate, p.covariance, p.delta, p.time, gated_scans=np.full(4, 7))
    assert made.gated_scans.tolist() == [7] * 4 and made.track_reinits.tolist() == [0] * 4
    assert made.track_consistent.dtype == bool and made.track_consistent.all()
    with pytest.raises(ValueError, match="unknown track-status field"):
        TeamPicture.build(p.uav_states, p.estimate, p.covariance, p.delta, p.time, gated=np.zeros(4))


def test_policies_take_the_picture_or_the_old_dict_alike():
    w = _world("paper-3uav", B=2, steps=10)
    for name in ("feedback", "lgvf", "pursuit"):
        a = make_policy(name, w).act_batch(TeamPicture.of(w))
        b = make_policy(name, w).act_batch(dict(TeamPicture.of(w)))
        np.testing.assert_array_equal(a, b)
    # a picture derived with dataclasses.replace steers by its own fields
    p = TeamPicture.of(w)
    est = p.estimate.copy()
    est[:, w.motion_model.pos_idx[0]] += 5_000.0
    moved = replace(p, estimate=est)
    pol = make_policy("pursuit", w)
    assert not np.array_equal(pol.guidance(moved)[0], pol.guidance(p)[0])


def test_of_fills_exactly_the_declared_fields():
    """``of`` bypasses the dataclass __init__ for speed: it must still set every field, and only those."""
    import dataclasses

    from uavtrack_env import scenarios
    from uavtrack_env.world import World

    w = World(scenarios.get("paper-3uav"), 2)
    w.reset(seeds=[1, 2])
    pic = TeamPicture.of(w)
    names = [f.name for f in dataclasses.fields(TeamPicture)]
    assert list(vars(pic)) == names
    rebuilt = TeamPicture(**{k: getattr(pic, k) for k in names})  # through the real __init__
    for k in names:
        assert (getattr(rebuilt, k) == getattr(pic, k)).all()


def test_separations_are_fim_bearing_separations_bit_for_bit():
    """The compiled delta is the numpy formula's numbers exactly, wraps near +-pi included."""
    from uavtrack_env.models.fim import bearing_separations
    from uavtrack_env.team import separations

    rng = np.random.default_rng(3)
    for B, N in ((1, 2), (1, 4), (5, 3), (64, 6)):
        est = rng.uniform(-1e5, 1e5, (B, 2))
        ang = rng.uniform(-np.pi, np.pi, (B, N))
        ang[:, 0] = np.pi - 1e-12  # pairs straddling the cut at +-pi
        if N > 1:
            ang[:, 1] = -np.pi + 1e-12
        r = rng.uniform(10.0, 1e5, (B, N))
        uav = est[:, None, :] + r[..., None] * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
        got, ref = separations(uav, est), bearing_separations(uav, est)
        assert got.shape == (B, N, N) and got.dtype == np.float64
        np.testing.assert_array_equal(got, ref)
    w = _world("paper-4uav", B=3, steps=20)
    np.testing.assert_array_equal(TeamPicture.of(w).delta, bearing_separations(w.uav_pos, w.estimate_xy))


def _oracle_env(w, b):
    """Env b's picture read straight from the World's arrays (copies), the old dict's types."""
    from uavtrack_env.models.fim import bearing_separations

    st = w.track_status[b]
    return {
        "uav_states": np.column_stack([w.uav_pos[b], w.uav_heading[b], w.uav_speed[b]]),
        "estimate": w.x[b].copy(),
        "covariance": w.P[b].copy(),
        "delta": bearing_separations(w.uav_pos, w.estimate_xy)[b],
        "time": (w.t * w.scenario.dt)[b],
        "track_age": st["age"],
        "steps_since_detection": st["since"],
        "gated_scans": st["gated"],
        "track_reinits": st["reinit"],
        "iterated_updates": st["iterated"],
        "track_consistent": np.bool_(st["inconsistent"] == 0),
        "state_age": np.zeros(w.n_uavs, dtype=np.int64),  # a perfect network: every state is current
    }


@pytest.mark.parametrize("name", ["paper-3uav", "maneuver-2uav"])
def test_team_info_is_the_env_picture_taken_when_built(name):
    """TeamInfo.of(world, b): the values and types of the World's env b at that moment, bit for
    bit, however late it is first read; reading, copying and comparing work as on the dict."""
    import copy
    import pickle

    from uavtrack_env.team import TeamInfo

    w = _world(name, B=3, steps=5)
    rng = np.random.default_rng(1)
    kept = []
    for _ in range(12):
        kept.append(([TeamInfo.of(w, b) for b in range(3)], [_oracle_env(w, b) for b in range(3)]))
        kept[-1][0][0]["estimate"]  # one of them read now, the others only after the World moved on
        w.act(rng.uniform(-1, 1, (3, w.n_uavs, 2)))
    for infos, oracles in kept:
        for info, ref in zip(infos, oracles):
            assert list(info) == list(info.keys()) == list(TeamPicture.FIELDS) and len(info) == len(ref)
            for k, v in ref.items():
                assert type(info[k]) is type(v), k
                np.testing.assert_array_equal(info[k], v)
                assert np.asarray(info[k]).dtype == np.asarray(v).dtype, k
    info, ref = kept[-1][0][1], kept[-1][1][1]
    # what TeamPicture.of(...).env(b) gives, and back into a picture
    env_dict = TeamPicture.of(w).env(1)
    assert TeamInfo.of(w, 1) == env_dict and TeamInfo.of(w, 1) != kept[0][0][1]
    assert TeamInfo.of(w, 1) == dict(reversed(list(env_dict.items())))  # key order aside, as dicts
    assert TeamInfo.of(w, 1) != {k: v for k, v in env_dict.items() if k != "delta"}
    back = TeamPicture.from_mapping({k: np.asarray(v)[None] for k, v in info.items()})
    np.testing.assert_array_equal(back.covariance[0], ref["covariance"])
    for c in (copy.deepcopy(info), pickle.loads(pickle.dumps(info))):
        assert c == info and c is not info
    assert dict(info).keys() == ref.keys() and info.get("x", 5) == 5 and "delta" in info and "x" not in info
    info["note"] = 1  # a mutable mapping, as the dict was
    assert info["note"] == 1 and "note" in list(info)
    with pytest.raises(KeyError):
        info["missing"]
