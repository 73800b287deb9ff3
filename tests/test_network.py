"""Decentralised fusion over lossy links (docs/model.md §8): the links, the per-UAV filters and
the per-agent pictures, against oracles that do not go through the network kernel.

The oracles: on a network that delivers everything, each UAV's filter is the fused filter (bit
for bit) and the decentralised laws fly today's trajectories; on a lossy or delayed network,
each UAV's filter is a replay of the World's recorded scans through the batched public filter
(``information_filter.predict`` + ``tracking.track_update``) with the links drawn by
``links.deliveries``; the settled filter of a delayed network is the fused one ``d`` steps back;
and each UAV's NEES is inside its chi-square band (the local filters are not optimistic).
"""

from __future__ import annotations

import numpy as np
import pytest

import uavtrack_env
from baselines import make_policy, metrics
from uavtrack_env import scenarios
from uavtrack_env.models import information_filter, links, rng, tracking
from uavtrack_env.models.targets import truth_in_model_order
from uavtrack_env.world import World

# a network that delivers every message at once (networked, so the per-UAV filters run)
PERFECT = {"comm_range": 1e12}


def _world(name="paper-3uav", n=3, seed0=500, **overrides) -> World:
    w = World(scenarios.get(name, **overrides), num_envs=n)
    w.reset(seeds=list(range(seed0, seed0 + n)))
    return w


def _fly(w: World, policy: str, decisions: int, on_substep=None) -> np.ndarray:
    # the UAV tracks of `decisions` decisions of a policy that decides per UAV on a network
    pol = make_policy(policy, w)
    pol.reset(seed=0)
    track = [w.uav_pos.copy()]
    for _ in range(decisions):
        w.act(pol.act_batch(w.team(), None), on_substep=on_substep)
        track.append(w.uav_pos.copy())
    return np.array(track)


# -- the links ---------------------------------------------------------------------------------


def test_the_link_key_is_the_batched_derivation_of_one_env():
    keys = rng.keys_from_seeds([1, 2, 3])
    salt = np.uint64(links.LINK_SALT)
    want = rng.derive_keys(keys, np.full(3, salt, dtype=np.uint64))
    assert [int(links.link_key(k)) for k in keys] == [int(k) for k in want]


def test_links_deliver_at_the_rate_asked_within_range_only():
    # 3 UAVs: 0 and 1 are 10 km apart, 2 is 50 km from both; comm_range 30 km cuts every link to 2
    keys = rng.keys_from_seeds(list(range(40)))
    uav = np.broadcast_to(np.array([[0.0, 0.0], [10e3, 0.0], [5e3, 50e3]]), (40, 3, 2))
    got = np.stack([links.deliveries(keys, k, uav, comm_range=30e3, p_link=0.7) for k in range(1, 51)])  # (T, B, N, N)
    assert got[..., [0, 1, 2], [0, 1, 2]].all()  # a UAV holds its own scan
    assert not got[..., 2, :2].any() and not got[..., :2, 2].any()  # out of range: never
    pair = np.concatenate([got[..., 0, 1].ravel(), got[..., 1, 0].ravel()])
    n = pair.size
    assert abs(pair.mean() - 0.7) < 4 * np.sqrt(0.7 * 0.3 / n)  # Bernoulli(p_link), 4 sigma
    # the two directions are independent draws (an erasure channel per directed link)
    both = (got[..., 0, 1] & got[..., 1, 0]).mean()
    assert abs(both - 0.49) < 4 * np.sqrt(0.49 * 0.51 / (n / 2))
    # a lone env draws the links it draws in a batch, and each step its own
    assert np.array_equal(links.deliveries(keys[7:8], 3, uav[7:8], comm_range=30e3, p_link=0.7)[0], got[2, 7])
    assert not np.array_equal(got[0], got[1])
    # the extremes take no draw: everything in range, or nothing between distinct UAVs
    assert links.deliveries(keys, 1, uav, comm_range=np.inf, p_link=1.0).all()
    none = links.deliveries(keys, 1, uav, comm_range=np.inf, p_link=0.0)
    assert none.sum() == 40 * 3  # the diagonal only


# -- a network that delivers everything is the fused filter -------------------------------------


@pytest.mark.parametrize("policy", ["feedback", "lgvf"])
def test_a_perfect_network_gives_every_uav_the_fused_filter_and_the_same_flight(policy):
    central, net = _world(), _world(**PERFECT)
    assert central.network is None and net.network is not None

    def same(w):
        for i in range(w.n_uavs):
            np.testing.assert_array_equal(w.network.x[:, i, 0], w.x)
            np.testing.assert_array_equal(w.network.P[:, i, 0], w.P)

    a = _fly(central, policy, 60)
    b = _fly(net, policy, 60, on_substep=same)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(central.x, net.x)
    # every picture is the fused one, its partner states fresh (age 0)
    for i, pic in enumerate(net.pictures()):
        np.testing.assert_array_equal(pic.estimate, central.x)
        np.testing.assert_array_equal(pic.uav_states, central.uav_states())
        assert (pic.state_age == 0).all()
    # every off-diagonal message of every step was delivered
    N = net.n_uavs
    np.testing.assert_array_equal(net.network.delivered, net.t * N * (N - 1))


def test_a_perfect_network_is_the_fused_filter_under_rho_too():
    central, net = _world(n=2), _world(n=2, **PERFECT)
    np.testing.assert_array_equal(_fly(central, "rho", 3), _fly(net, "rho", 3))
    np.testing.assert_array_equal(central.x, net.x)


# -- a lossy, delayed network against a replay of the recorded scans ----------------------------


class _Replay:
    """Each UAV's filters from the World's recorded scans and ``links.deliveries``: the settled
    filter takes step ``k - d``'s delivered scans, the current one re-runs the settled one over the
    later steps with the UAV's own scans (docs/model.md §8.3)."""

    def __init__(self, w: World):
        sc = w.scenario
        self.w, self.d, self.N = w, int(sc.comm_delay), w.n_uavs
        self.kw = dict(
            model=w.motion_model, sigma_r=sc.sigma_r, sigma_theta=sc.sigma_theta, params=w.track_params,
            min_fuse_range=sc.min_fuse_range, sensor=sc.sensor,
        )  # fmt: skip
        net = w.network
        # (x, P, status, nis) per UAV, the settled filter, from the reset's shared start
        self.settled = [
            [net.x[:, i, 0].copy(), net.P[:, i, 0].copy(), net.status[:, i, 0].copy(), net.nis[:, i, 0].copy()]
            for i in range(self.N)
        ]
        self.history = []  # (uav_xy, z, detected, delivered) of each step

    def _step(self, f, uav, z, use):
        x_pred, P_pred, Y_pred = information_filter.predict(f[0], f[1], self.kw["model"])
        x, _, P = tracking.track_update(
            x_pred, P_pred, Y_pred, uav_xy=uav, z=z, use=use, status=f[2], nis_buf=f[3], **self.kw
        )
        f[0], f[1] = x, P

    def record(self, w: World) -> None:
        """``on_substep``: one step of every UAV's replayed filters."""
        k = int(w.t[0])
        sc = w.scenario
        self.history.append(
            (
                w.uav_pos.copy(),
                w.z.copy(),
                w.detected.copy(),
                links.deliveries(w.keys, k, w.uav_pos, comm_range=sc.comm_range, p_link=sc.p_link),
            )
        )
        self.current = []
        for i in range(self.N):
            if k - self.d >= 1:
                uav, z, det, link = self.history[k - self.d - 1]
                self._step(self.settled[i], uav, z, det & link[:, i, :])
            f = [a.copy() for a in self.settled[i]]
            for s in range(max(k - self.d + 1, 1), k + 1):
                uav, z, det, _ = self.history[s - 1]
                own = np.zeros_like(det)
                own[:, i] = det[:, i]
                self._step(f, uav, z, own)
            self.current.append(f)
        for i in range(self.N):
            np.testing.assert_array_equal(w.network.x[:, i, 0], self.current[i][0], err_msg=f"UAV {i} step {k}")
            np.testing.assert_array_equal(w.network.P[:, i, 0], self.current[i][1], err_msg=f"UAV {i} step {k}")
            assert (w.network.status[:, i, 0] == self.current[i][2]).all()


@pytest.mark.parametrize(
    "delay, sensor",
    [(0, "range_bearing"), (2, "range_bearing"), (2, ("range_bearing", "bearing_only", "range_only"))],
    ids=["nodelay", "delay", "delay-mixed"],
)
def test_each_uavs_filter_is_a_replay_of_the_scans_its_links_delivered(delay, sensor):
    # a team with a sensor per UAV (issue 25 item 4) carries NaN-padded scans in its messages
    w = _world(p_link=0.5, comm_range=30e3, comm_delay=delay, sensor=sensor)
    replay = _Replay(w)
    _fly(w, "feedback", 50, on_substep=replay.record)
    # the estimates really differ between UAVs, and from the fused one: the test is not the identity
    x = w.network.x[:, :, 0]
    assert np.abs(x[:, 0] - x[:, 1]).max() > 0 and np.abs(x[:, 0] - w.x).max() > 0
    # the delivered count is the replayed links' off-diagonal
    n = sum(link.sum(axis=(1, 2)) - w.n_uavs for *_, link in replay.history)
    np.testing.assert_array_equal(w.network.delivered, n)
    # partner states: the last delivered message's, with its age
    k = int(w.t[0])
    for b in range(w.n_envs):
        for i in range(w.n_uavs):
            for j in range(w.n_uavs):
                if i == j:
                    continue
                sent = [s for s in range(1, k - delay + 1) if replay.history[s - 1][3][b, i, j]]
                want = sent[-1] if sent else 0
                assert w.network.known_t[b, i, j] == want
                if sent:
                    np.testing.assert_array_equal(w.network.known[b, i, j, :2], replay.history[want - 1][0][b, j])
    ages = w.pictures()[0].state_age
    np.testing.assert_array_equal(ages, w.t[:, None] - w.network.known_t[:, 0])


def test_a_delayed_perfect_network_settles_on_the_fused_filter_d_steps_back():
    d = 3
    w = _world(comm_delay=d, **PERFECT)
    fused = []

    def check(w):
        fused.append((w.x.copy(), w.P.copy()))
        k = int(w.t[0])
        if k > d:
            for i in range(w.n_uavs):
                np.testing.assert_array_equal(w.network.x[:, i, 1], fused[k - d - 1][0])
                np.testing.assert_array_equal(w.network.P[:, i, 1], fused[k - d - 1][1])

    _fly(w, "feedback", 30, on_substep=check)
    assert len(fused) > 3 * d
    # the current filter knows less than the fused one now (only its own scans of the last d steps)
    cur = w.network.P[:, :, 0]
    assert (np.linalg.det(cur[..., :2, :2]) >= 0).all()
    assert (np.trace(w.network.P[:, 0, 0], axis1=1, axis2=2) > np.trace(w.P, axis1=1, axis2=2)).all()


# -- consistency -------------------------------------------------------------------------------


@pytest.mark.parametrize("overrides", [{"p_link": 0.5}, {"p_link": 0.5, "comm_delay": 3}], ids=["loss", "loss+delay"])
def test_no_uavs_filter_is_optimistic_on_a_lossy_network(overrides):
    # per-UAV position NEES over 24 seeds, steps 100..600: the mean at or below the upper 95 %
    # chi-square(2) band (double counting a partner's scan would give about twice the NEES)
    M = 24
    w = _world(n=M, seed0=2000, **overrides)
    pi = list(w.motion_model.pos_idx)
    nees = []

    def rec(w):
        if w.t[0] < 100:
            return
        e = (w.network.x[:, :, 0] - truth_in_model_order(w.truth, w.motion_model)[:, None])[..., pi]
        P = w.network.P[:, :, 0][:, :, pi][:, :, :, pi]
        nees.append(np.einsum("bni,bnij,bnj->bn", e, np.linalg.inv(P), e))

    while w.t[0] < 600:
        _fly(w, "feedback", 1, on_substep=rec)
    per_seed = np.array(nees).mean(axis=0)  # (M, N): each seed's time average
    lo, hi = metrics.nees_band(M, 2)
    for i in range(w.n_uavs):
        assert per_seed[:, i].mean() <= hi, f"UAV {i}: NEES {per_seed[:, i].mean():.2f} above {hi:.2f}"
        assert per_seed[:, i].mean() >= 0.5 * lo  # and not grossly pessimistic either


# -- replay and batch independence ------------------------------------------------------------


def test_a_network_replays_bit_for_bit_and_an_env_sees_the_same_links_alone_or_batched():
    lossy = {"p_link": 0.5, "comm_range": 40e3, "comm_delay": 1}
    batch = _world(n=3, seed0=70, **lossy)
    lone = World(scenarios.get("paper-3uav", **lossy), num_envs=1)
    lone.reset(seeds=[71])
    turn = np.linspace(-1, 1, 3)
    for _ in range(40):
        batch.step(np.tile(turn, (3, 1)), np.full((3, 3), 0.8))
        lone.step(turn[None], np.full((1, 3), 0.8))
    for name, arr in batch.network._asdict().items():
        np.testing.assert_array_equal(arr[1], getattr(lone.network, name)[0], err_msg=name)
    snap = batch.snapshot()
    assert any(k.startswith("network.") for k in snap)
    after = []
    for _ in range(2):
        batch.restore(snap)
        for _ in range(15):
            batch.step(np.tile(turn, (3, 1)), np.full((3, 3), 0.6))
        after.append({k: v.copy() for k, v in batch.network._asdict().items()})
    for k in after[0]:
        np.testing.assert_array_equal(after[0][k], after[1][k], err_msg=k)


# -- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field,value",
    [
        ("p_link", 1.5),
        ("p_link", -0.1),
        ("p_link", float("nan")),
        ("comm_range", -1.0),
        ("comm_range", float("nan")),
        ("comm_delay", -1),
        ("comm_delay", 2.5),
        ("comm_delay", scenarios.MAX_COMM_DELAY + 1),
    ],
)
def test_bad_network_fields_are_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=rf"{field}="):
        scenarios.get("paper-2uav", **{field: value})
    with pytest.raises(ValueError, match=rf"{field}="):
        uavtrack_env.parallel_env("paper-2uav", **{field: value})


# -- the agent faces ---------------------------------------------------------------------------


def test_pettingzoo_api_and_seed_tests_pass_on_a_lossy_network():
    from pettingzoo.test import parallel_api_test, parallel_seed_test

    kw = dict(horizon=80, p_link=0.5, comm_range=40e3, comm_delay=1)
    parallel_api_test(uavtrack_env.parallel_env("paper-3uav", **kw), num_cycles=100)
    parallel_seed_test(lambda: uavtrack_env.parallel_env("paper-3uav", **kw), num_cycles=60)


def test_each_agent_sees_its_own_filter_and_its_partners_last_received_states():
    env = uavtrack_env.parallel_env("paper-3uav", p_link=0.3, comm_range=30e3)
    obs, infos = env.reset(seed=5)
    pol = make_policy("feedback", env)
    for _ in range(40):
        obs, _, _, _, infos = env.step(pol.act(obs, infos))
    w = env.world
    for i, agent in enumerate(env.agents):
        team = infos[agent]["team"]
        np.testing.assert_array_equal(
            team["estimate"][0] if team["estimate"].ndim > 1 else team["estimate"], w.network.x[0, i, 0]
        )
        np.testing.assert_array_equal(np.ravel(team["state_age"]), w.t[0] - w.network.known_t[0, i])
    est = [np.ravel(infos[a]["team"]["estimate"]) for a in env.agents]
    assert not np.array_equal(est[0], est[1])  # the pictures really differ
    # the observations are each agent's own: an agent's vector changes with its filter
    central = uavtrack_env.parallel_env("paper-3uav")
    c_obs, _ = central.reset(seed=5)
    assert obs[env.agents[0]].shape == c_obs[central.agents[0]].shape
    # the truth stays for evaluation
    assert "truth" in infos[env.agents[0]]
