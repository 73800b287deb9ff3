"""Track management (docs/model.md §6): nominal numbers unchanged, sparse sensing consistent.

Three kinds of check:

* On the paper's nominal presets the new steps never act (zero guarded steps for the scripted
  policies over whole episodes) and the numbers equal those of the filter before track
  management existed: per-episode values recorded from commit d799fa1 with a fixed action
  script (exact on the machine that recorded them; the 1e-12 tolerance only absorbs a libm's
  last-bit differences elsewhere, while any firing of the new logic moves them by far more).
* Under sparse sensing the average NEES lies inside its 95 % band or below it, and no final
  error exceeds 10x the filter's claimed 3-sigma; the same checks fail with the steps off
  (which is the old filter), so the fast versions have teeth.
* The track status is reported, replays bit for bit (env b of a batch == a lone env, any thread
  count), and a corrupted track is gated, flagged and restarted.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from baselines.consistency import run_consistency
from baselines.evaluation import EpisodeSpec, episode_records, run_episodes
from uavtrack_env import scenarios
from uavtrack_env.models import filters
from uavtrack_env.models.kinematics import turn_fraction_for_heading
from uavtrack_env.parallel import UavTrackParallelEnv
from uavtrack_env.world import World

#: Scenario overrides that switch every track-management step off: the old filter.
OFF = {"track_init_index": math.inf, "track_iterate_index": math.inf, "track_gate_coast": 10**9}


def _scripted_run(name, seeds, **over):
    """A fixed action script (no policy): per-episode position RMS and final estimated x."""
    sc = scenarios.get(name, **over)
    w = World(sc, num_envs=len(seeds))
    w.reset(seeds=list(seeds))
    N = sc.n_uavs
    i, j = w.motion_model.pos_idx
    acc = np.zeros(len(seeds))
    ph = np.arange(N)[None, :]
    while not w.truncated.all():
        t = w.t[0] * sc.dt
        turn = np.broadcast_to(0.6 * np.sin(2 * np.pi * t / 300.0 + ph), (len(seeds), N))
        speed = np.broadcast_to(0.3 * np.cos(2 * np.pi * t / 200.0 + ph), (len(seeds), N))
        w.step(turn, speed)
        e = w.x - w.truth_state()
        acc += e[:, i] ** 2 + e[:, j] ** 2
    return np.sqrt(acc / sc.n_steps), w.x[:, i].copy(), w


# recorded with the filter of commit d799fa1 (before track management), seeds 0, 1, 2
_BEFORE = {
    "paper-2uav": (
        [27.457869644313806, 30.65470564353289, 28.16700276332241],
        [82182.00847912706, 83852.14321736083, 79555.84439288746],
    ),
    "paper-3uav": (
        [9.406779232375277, 11.658069233751707, 13.227469621248623],
        [82170.40887371144, 83854.16694699394, 79559.04310787121],
    ),
    "paper-4uav": (
        [7.855045599705577, 8.880606402202053, 7.659548651267848],
        [82172.29582668484, 83854.0772869796, 79562.25538323172],
    ),
    "maneuver-2uav": (
        [44.30001697150867, 46.77489318066055, 48.84157183568252],
        [90612.12452590931, 90595.80466675958, 90577.0742673095],
    ),
    "maneuver-3uav": (
        [15.554082610845096, 16.693717454907624, 16.980605053176767],
        [90594.64561943448, 90593.6972060359, 90589.40778947243],
    ),
    "maneuver-4uav": (
        [11.504445339827408, 12.793763543434446, 12.809355059308318],
        [90599.08414228776, 90596.02131102448, 90591.70467625235],
    ),
    "random-2uav": (
        [27.02642558534947, 28.02646612388869, 21.31008405430827],
        [90097.2815818404, 81392.79676076132, 79181.18262006015],
    ),
}


@pytest.mark.parametrize("name", list(_BEFORE))
def test_nominal_numbers_equal_the_filter_before_track_management(name):
    rms, final_x, w = _scripted_run(name, (0, 1, 2))
    np.testing.assert_allclose(rms, _BEFORE[name][0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(final_x, _BEFORE[name][1], rtol=1e-12, atol=0)
    ts = w.track_status
    assert (ts["guarded"] == 0).all() and (ts["gated"] == 0).all()
    assert (ts["reinit"] == 0).all() and (ts["iterated"] == 0).all()


def _policy_run(name, policy, seeds, **over):
    from baselines import make_policy

    w = World(scenarios.get(name, **over), num_envs=len(seeds))
    w.reset(seeds=list(seeds))
    pol = make_policy(policy, w)
    pol.reset(seed=seeds[0])
    i, j = w.motion_model.pos_idx
    eta = [0.0]
    xs = []

    def rec(w):
        # the largest nonlinearity index any scan met, from the prior the next step will predict
        xp, Pp, _ = filters.predict(w.x, w.P, w.motion_model)
        lam = np.linalg.eigvalsh(Pp[:, [i, j]][:, :, [i, j]])[:, -1]
        r = np.maximum(np.hypot(*(xp[:, None, [i, j]] - w.uav_pos).transpose(2, 0, 1)), w.scenario.min_fuse_range)
        eta[0] = max(eta[0], float((lam[:, None] / (r * w.scenario.sigma_r)).max()))
        xs.append(np.concatenate([w.x.ravel(), w.P.ravel()]))

    while not w.truncated.all():
        w.act(pol.act_batch(w.team()), on_substep=rec)
    return w, np.array(xs), eta[0]


@pytest.mark.parametrize(
    "name,policy,seeds",
    [
        ("paper-2uav", "feedback", (0, 1, 2, 3)),
        ("paper-2uav", "lgvf", (0, 1, 2, 3)),
        ("maneuver-3uav", "feedback", (0, 1)),
        ("maneuver-3uav", "lgvf", (0, 1)),
        ("paper-4uav", "lgvf", (5,)),
    ],
)
def test_nominal_policies_never_trigger_track_management(name, policy, seeds):
    w, xs, eta = _policy_run(name, policy, seeds)
    ts = w.track_status
    assert (ts["guarded"] == 0).all(), ts
    assert (ts["reinit"] == 0).all() and (ts["gated"] == 0).all()
    # not by a hair: the widest prior any scan met is far below the iterate threshold
    assert eta < 0.2 * w.scenario.track_iterate_index, eta
    w_off, xs_off, _ = _policy_run(name, policy, seeds, **OFF)
    assert np.array_equal(xs, xs_off)  # bit for bit the filter with every step switched off


_SHIPPED = Path(__file__).resolve().parents[1] / "baselines" / "models" / "ppo_paper-2uav.zip"


@pytest.mark.skipif(not _SHIPPED.exists(), reason="the shipped model is not in this checkout")
def test_shipped_model_never_triggers_track_management():
    from baselines import make_policy
    from uavtrack_env.observations import observe

    def run(**over):
        w = World(scenarios.get("paper-2uav", **over), num_envs=2)
        w.reset(seeds=[0, 1])
        pol = make_policy(f"ppo:{_SHIPPED}", w)
        pol.reset(seed=0)
        xs = []
        while not w.truncated.all():
            w.act(
                pol.act_batch(w.team(), observe(w) if pol.uses_observations else None),
                on_substep=lambda w: xs.append(np.concatenate([w.x.ravel(), w.P.ravel()])),
            )
        return w, np.array(xs)

    w, xs = run()
    assert (w.track_status["guarded"] == 0).all()
    assert np.array_equal(xs, run(**OFF)[1])


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-2uav", "paper-3uav", "maneuver-2uav", "maneuver-4uav"])
@pytest.mark.parametrize("policy", ["feedback", "lgvf", "rho"])
def test_nominal_policies_never_trigger_track_management_many_seeds(name, policy):
    seeds = tuple(range(4)) if policy == "rho" else tuple(range(16))
    w, _, eta = _policy_run(name, policy, seeds)
    assert (w.track_status["guarded"] == 0).all()
    assert eta < 0.2 * w.scenario.track_iterate_index, eta


# --------------------------------------------------------------------------- sparse sensing
def _check(res, must_pass=True):
    lo, hi = res["nees_band"]
    ok = res["nees_mean"] <= hi and max(res["err_ratio"]) <= 10.0
    label = (
        f"{res['policy']} {res['overrides']}: NEES {res['nees_mean']:.3g} (band {lo:.3g}-{hi:.3g}), "
        f"worst error / claimed 3-sigma {max(res['err_ratio']):.3g}"
    )
    assert ok == must_pass, label


@pytest.mark.parametrize(
    "policy,over",
    [
        ("lgvf", {"max_range": 20_000.0}),
        ("feedback", {"max_range": 20_000.0}),
        ("feedback", {"max_range": 50_000.0}),
    ],
)
def test_sparse_sensing_consistent_and_old_filter_not(policy, over):
    # 8 seeds over the whole 1500 s: the first detection comes late (~850 s at 20 km)
    _check(run_consistency(policy, "paper-2uav", range(8), **over))
    _check(run_consistency(policy, "paper-2uav", range(8), **over, **OFF), must_pass=False)


def test_rare_detections_long_horizon_consistent_and_old_filter_not():
    # the issue's case: pursuit with p_detect 1e-3 coasts the cue for ~10 minutes between scans
    over = {"p_detect": 1e-3, "horizon": 6000.0}
    _check(run_consistency("pursuit", "paper-2uav", range(16), **over))
    _check(run_consistency("pursuit", "paper-2uav", range(16), **over, **OFF), must_pass=False)


def _overflight_nees(p_detect, max_range, B=16, steps=800):
    """UAV 0 flies at the target, passes over it and turns back; UAV 1 wanders. Mean NEES, band, worst ratio."""
    sc = scenarios.get(
        "paper-2uav",
        uav_starts=((66_000.0, 66_000.0), (-2000.0, 2000.0)),
        start_jitter_xy=500.0,
        horizon=float(steps),
        p_detect=p_detect,
        max_range=max_range,
    )
    w = World(sc, B)
    w.reset(seeds=list(range(B)))
    g = np.random.default_rng(3)
    total, n, min_r = 0.0, 0, np.inf
    i, j = w.motion_model.pos_idx
    for k in range(steps):
        d = w.target_xy - w.uav_pos[:, 0]
        turn = np.empty((B, 2))
        turn[:, 0] = turn_fraction_for_heading(np.arctan2(d[:, 1], d[:, 0]), w.uav_heading[:, 0], sc.dt, sc.omega_max)
        turn[:, 1] = g.uniform(-1, 1, B)
        w.step(turn, np.zeros((B, 2)))
        min_r = min(min_r, np.hypot(*d.T).min())
        if k >= 50:
            e = w.x - w.truth_state()
            total += np.einsum("bi,bi->", e, np.linalg.solve(w.P, e[..., None])[..., 0])
            n += B
    e = w.x - w.truth_state()
    ratio = np.hypot(e[:, i], e[:, j]) / (3 * np.sqrt(w.P[:, i, i] + w.P[:, j, j]))
    from baselines.metrics import nees_band

    return total / n, nees_band(B, w.motion_model.dim), ratio.max(), min_r


@pytest.mark.parametrize("p_detect,max_range", [(1.0, 20_000.0), (0.1, math.inf)])
def test_overflight_with_sparse_sensing_consistent(p_detect, max_range):
    nees, (lo, hi), ratio, min_r = _overflight_nees(p_detect, max_range)
    assert min_r < 200.0  # the overflight happened
    assert nees <= hi and ratio <= 10.0, (nees, hi, ratio)


@pytest.mark.slow
@pytest.mark.parametrize(
    "over",
    [{"max_range": 150_000.0}, {"max_range": 50_000.0}, {"max_range": 20_000.0}, {"p_detect": 0.5}, {"p_detect": 0.1}],
)
@pytest.mark.parametrize("policy", ["feedback", "lgvf", "pursuit"])
def test_sensing_ladder_consistent(policy, over):
    _check(run_consistency(policy, "paper-2uav", range(32), **over))


@pytest.mark.slow
@pytest.mark.parametrize("p_detect,max_range", [(0.5, math.inf), (0.1, 20_000.0), (1.0, 50_000.0)])
def test_overflight_ladder_consistent(p_detect, max_range):
    nees, (lo, hi), ratio, _ = _overflight_nees(p_detect, max_range, B=32, steps=1500)
    assert nees <= hi and ratio <= 10.0, (nees, hi, ratio)


@pytest.mark.slow
@pytest.mark.parametrize("over", [{"max_range": 20_000.0}, {"max_range": 50_000.0}, {"p_detect": 0.1}])
@pytest.mark.parametrize("policy", ["feedback", "lgvf", "rho"])
def test_done_when_targets_32_seeds(policy, over):
    """The issue's targets: 32 seeds, paper-2uav, 1500 s, NEES after 50 s in band or below, error <= 10x 3-sigma."""
    _check(run_consistency(policy, "paper-2uav", range(32), **over))


# --------------------------------------------------------------------------- large bearing noise
@pytest.mark.parametrize("policy", ["feedback", "pursuit"])
@pytest.mark.parametrize("deg", [5.0, 10.0])
def test_large_bearing_noise_consistent_and_old_filter_not(policy, deg):
    # the issue's ladder (16 seeds): the tangent-at-the-measurement first fix was km off with a
    # claimed ~100 m; refined on the range arcs (filters.initialise, docs/model.md §6) NEES is in band
    over = {"sigma_theta": math.radians(deg), "horizon": 600.0}
    _check(run_consistency(policy, "paper-2uav", range(16), **over))
    _check(run_consistency(policy, "paper-2uav", range(16), **over, **OFF), must_pass=False)


@pytest.mark.slow
@pytest.mark.parametrize("policy", ["feedback", "pursuit", "lgvf", "rho"])
@pytest.mark.parametrize("deg", [2.0, 5.0, 10.0])
@pytest.mark.parametrize("name", ["paper-2uav", "paper-4uav", "maneuver-3uav"])
def test_large_bearing_noise_ladder_consistent(name, policy, deg):
    _check(run_consistency(policy, name, range(32), sigma_theta=math.radians(deg)))


# --------------------------------------------------------------------------- track status
_SPARSE = {"max_range": 30_000.0, "p_detect": 0.3, "horizon": 900.0}


def test_team_and_infos_report_track_status():
    w = World(scenarios.get("paper-2uav", **_SPARSE), num_envs=3)
    w.reset(seeds=[0, 1, 2])
    team = w.team()
    for k in ("track_age", "steps_since_detection", "gated_scans", "track_reinits", "iterated_updates"):
        assert team[k].shape == (3,) and team[k].dtype == np.int64
    assert team["track_consistent"].dtype == bool and team["track_consistent"].all()
    # out of range at the start: the track is the cue, never fed by a scan
    assert (team["steps_since_detection"] == 1).all() and (team["track_age"] == 0).all()
    for _ in range(900):
        w.step(np.zeros((3, 2)), np.zeros((3, 2)))
    team = w.team()
    # flying straight from the start, the UAVs reach the target's range: initiated from the scan
    assert (team["track_reinits"] >= 1).all()
    assert (team["steps_since_detection"] < 900).all()
    env = UavTrackParallelEnv("paper-2uav", **_SPARSE)
    _, infos = env.reset(seed=4)
    assert infos["uav_0"]["team"]["steps_since_detection"] == 1
    assert bool(infos["uav_1"]["team"]["track_consistent"]) and infos["uav_0"]["team"]["gated_scans"] == 0


def _sparse_world(B, threads=1, seeds=None):
    w = World(
        scenarios.get("paper-2uav", **_SPARSE, uav_starts=((60_000.0, 60_000.0), (0.0, 0.0))),
        num_envs=B,
        threads=threads,
    )
    w.reset(seeds=list(range(B)) if seeds is None else seeds)
    return w


def _fly(w, acts):
    for a in acts:
        w.act(np.ascontiguousarray(a))
    return w


def test_track_status_replays_bit_for_bit_and_ignores_threads():
    acts = np.random.default_rng(0).uniform(-1, 1, (600, 6, 2, 2))
    batch = _fly(_sparse_world(6), acts)
    assert batch.track_status["guarded"].sum() > 0  # the new logic really ran
    assert batch.track_status["reinit"].sum() > 0
    threaded = _fly(_sparse_world(6, threads=2), acts)
    for name in ("x", "P", "Y", "track_status", "nis_window"):
        assert np.array_equal(getattr(batch, name), getattr(threaded, name)), name
    lone = _fly(_sparse_world(1, seeds=[4]), acts[:, 4:5])
    for name in ("x", "P", "track_status", "nis_window"):
        assert np.array_equal(getattr(batch, name)[4], getattr(lone, name)[0]), name


def _corrupt(offset, std, steps=30):
    """Two envs flown 20 s; env 1's estimate is then moved ``offset`` off with a ``std`` covariance."""
    sc = scenarios.get("paper-2uav", horizon=200.0)
    w = World(sc, num_envs=2)
    w.reset(seeds=[0, 1])
    for _ in range(20):
        w.step(np.zeros((2, 2)), np.zeros((2, 2)))
    assert w.team()["track_consistent"].all()
    i, j = w.motion_model.pos_idx
    w.x[1, i] += offset
    w.P[1] = np.diag(np.where(np.isin(np.arange(w.motion_model.dim), (i, j)), std**2, 1.0))
    w.Y[1] = np.linalg.inv(w.P[1])
    flags = []
    for _ in range(steps):
        w.step(np.zeros((2, 2)), np.zeros((2, 2)))
        flags.append(bool(w.team()["track_consistent"][1]))
    return w, flags


def test_corrupted_wide_track_is_gated_flagged_and_restarted():
    # 8 km off while claiming 1.5 km: wide enough at ~110 km (eta ~ 2) to be guarded, and 5 sigma off
    w, flags = _corrupt(8000.0, 1500.0)
    team, K = w.team(), w.scenario.track_reinit_gated
    assert team["gated_scans"][1] == 2 * K  # both UAVs' scans, until the restart
    assert team["track_reinits"][1] == 1 and team["track_age"][1] == 30 - K
    assert not any(flags[: K - 1]) and all(flags[K - 1 :])  # flagged while gated; the restart clears the window
    assert np.hypot(*(w.estimate_xy[1] - w.target_xy[1])) < 100.0
    # env 0 untouched: the plain filter
    assert team["gated_scans"][0] == 0 and team["track_reinits"][0] == 0
    assert (w.track_status["guarded"][0]) == 0


def test_corrupted_narrow_track_is_flagged_not_gated():
    # 5 km off while claiming 500 m: too narrow for the guard (eta ~ 0.2), so the update takes the
    # scans in (and pulls the estimate back) but the windowed NIS test reports the jump: flagged
    # while the jump's innovation is in the window (W steps), then for W passing tests after it
    w, flags = _corrupt(5000.0, 500.0, steps=50)
    W = w.scenario.track_nis_window
    assert w.team()["gated_scans"][1] == 0
    first = flags.index(True)  # the jump's innovations fail for a step or two while it is pulled back
    assert 2 * W - 1 <= first <= 2 * W + 1 and all(flags[first:]), flags
    assert np.hypot(*(w.estimate_xy[1] - w.target_xy[1])) < 100.0


def test_episode_records_carry_track_status():
    res = run_episodes(EpisodeSpec("pursuit", "paper-2uav", overrides=_SPARSE), [0, 1], record_tracks=False)
    recs = episode_records(res)
    s = res["series"]
    assert s["steps_since_detection"].shape == (2, 900)
    for b, r in enumerate(recs):
        # the records are the series' final counters and their summaries, by hand
        assert r["track_reinits"] == s["track_reinits"][b, -1] >= 1
        assert r["gated_scans"] == s["gated_scans"][b, -1] and r["iterated_updates"] == s["iterated_updates"][b, -1]
        assert r["max_steps_since_detection"] == s["steps_since_detection"][b].max() > 10
        assert r["inconsistent_frac"] == pytest.approx(1.0 - s["track_consistent"][b].mean())


@pytest.mark.parametrize(
    "field,value",
    [
        ("track_init_index", 0.0),
        ("track_iterate_index", float("nan")),
        ("track_iterations", 0),
        ("track_gate", 0.0),
        ("track_gate", 1.5),
        ("track_gate_coast", 1.5),
        ("track_reinit_gated", 0),
        ("track_nis_window", 0),
        ("track_nis_level", 1.0),
        ("track_iterations", True),
    ],
)
def test_bad_track_options_raise(field, value):
    with pytest.raises(ValueError, match=field):
        scenarios.get("paper-2uav", **{field: value})
