"""The network metrics of ``baselines.evaluation``/``metrics``, the comms and passive tasks, and the
degradation study's page.

Oracles: a small lossy World stepped by hand beside ``run_episodes`` (same scenario, seeds and
policy, so the same flights), its per-UAV errors, NEES (``inv``, not the ``solve`` the metric
uses), pair disagreement (a loop over the pairs) and delivered messages (``links.deliveries``'
own draws) recomputed with numpy; a network that delivers everything, whose local filters are the
fused one; the records of a perfect network, which must carry exactly the fields they always had.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from baselines import degradation_study, make_policy, metrics, tasks
from baselines.evaluation import NETWORK_SERIES, SERIES, TRACK_SERIES, EpisodeSpec, episode_records, run_episodes
from uavtrack_env import scenarios
from uavtrack_env.models import links
from uavtrack_env.models.targets import truth_in_model_order
from uavtrack_env.world import World

LOSSY = {"horizon": 40.0, "p_link": 0.6, "comm_range": 5_000.0}
SEEDS = [11, 12]
#: What a perfect network's episode record holds (the fields before the network existed)
RECORD_FIELDS = {
    "seed", "pos_rms", "vel_rms", "entropy_mean", "nees_mean", "formation_time", "return", "pcrlb_rms",
    "geometry_bound_rms", "min_range_m", "min_separation_m", "time_inside_s", "standoff_violation",
    "arrival_time_s", "far_range_window_m", "far_range_end_m", "time_outside_s", "arrival_violation", "violation",
    "gated_scans", "track_reinits", "iterated_updates", "max_steps_since_detection", "inconsistent_frac",
}  # fmt: skip
NETWORK_FIELDS = {
    "uav_pos_rms", "uav_pos_rms_worst", "uav_nees", "fused_pos_rms", "fused_nees", "disagreement_rms",
    "messages_delivered", "delivery_rate",
}  # fmt: skip


def _by_hand(overrides: dict, seeds) -> dict:
    """Fly ``pursuit`` as ``run_episodes`` does and keep, per step, what the metrics are made of."""
    sc = scenarios.get("paper-3uav", **overrides)
    w = World(sc, num_envs=len(seeds))
    w.reset(seeds=list(seeds))
    pol = make_policy("pursuit", w)
    pol.reset(seed=seeds[0])
    keep = {k: [] for k in ("truth", "own_x", "own_P", "x", "P", "delivered", "links")}

    def record(w):
        keep["truth"].append(truth_in_model_order(w.truth, w.motion_model))
        keep["own_x"].append(w.network.x[:, :, 0].copy())
        keep["own_P"].append(w.network.P[:, :, 0].copy())
        keep["x"].append(w.x.copy())
        keep["P"].append(w.P.copy())
        keep["delivered"].append(w.network.delivered.copy())
        keep["links"].append(
            links.deliveries(w.keys, int(w.t[0]), w.uav_pos, comm_range=sc.comm_range, p_link=sc.p_link)
        )

    while not w.truncated.all():
        w.act(pol.act_batch(w.team(), None), on_substep=record)
    out = {k: np.stack(v, axis=1) for k, v in keep.items()}  # (M, T, ...)
    out["pi"], out["vi"] = list(w.motion_model.pos_idx), list(w.motion_model.vel_idx)
    return out


@pytest.fixture(scope="module")
def lossy():
    res = run_episodes(EpisodeSpec("pursuit", "paper-3uav", overrides=LOSSY), SEEDS, record_tracks=False)
    return res, _by_hand(LOSSY, SEEDS)


def test_network_series_against_a_hand_computation(lossy):
    res, h = lossy
    s, pi, vi = res["series"], h["pi"], h["vi"]
    M, T, N = len(SEEDS), 40, 3
    assert set(s) == {*SERIES, *TRACK_SERIES, "reward", *NETWORK_SERIES}
    assert s["uav_pos_sq"].shape == s["uav_nees"].shape == (M, T, N) and s["fused_pos_sq"].shape == (M, T)
    own = h["own_x"] - h["truth"][:, :, None, :]  # (M, T, N, n)
    uav_sq = (own[..., pi] ** 2).sum(axis=-1)
    nees = np.einsum("mtni,mtnij,mtnj->mtn", own, np.linalg.inv(h["own_P"]), own)
    np.testing.assert_allclose(s["uav_pos_sq"], uav_sq, rtol=1e-12)
    np.testing.assert_allclose(s["uav_nees"], nees, rtol=1e-9)
    # the headline's source is the UAVs' own errors, averaged; the fused error stays beside it
    np.testing.assert_allclose(s["pos_sq"], uav_sq.mean(axis=-1), rtol=1e-12)
    np.testing.assert_allclose(s["vel_sq"], (own[..., vi] ** 2).sum(axis=-1).mean(axis=-1), rtol=1e-12)
    np.testing.assert_allclose(s["nees"], nees.mean(axis=-1), rtol=1e-9)
    fused = h["x"] - h["truth"]
    np.testing.assert_allclose(s["fused_pos_sq"], (fused[..., pi] ** 2).sum(axis=-1), rtol=1e-12)
    np.testing.assert_allclose(
        s["fused_nees"], np.einsum("mti,mtij,mtj->mt", fused, np.linalg.inv(h["P"]), fused), rtol=1e-9
    )
    est = h["own_x"][..., pi]
    pairs = [((est[..., i, :] - est[..., j, :]) ** 2).sum(axis=-1) for i, j in itertools.combinations(range(N), 2)]
    np.testing.assert_allclose(s["disagreement_sq"], np.mean(pairs, axis=0), rtol=1e-12)
    assert (s["disagreement_sq"] > 0).any()  # 5 km and p = 0.6: the UAVs really disagree
    # messages: the links' own draws, off the diagonal, summed over the steps
    sent = (h["links"].sum(axis=(-1, -2)) - N).cumsum(axis=1)
    np.testing.assert_array_equal(s["messages_delivered"], sent)
    np.testing.assert_array_equal(s["messages_delivered"], h["delivered"])
    assert 0 < sent[:, -1].max() < T * N * (N - 1)


def test_network_records_are_the_series_reduced_by_hand(lossy):
    res, h = lossy
    s, N, T = res["series"], 3, 40
    recs = episode_records(res)
    for m, r in enumerate(recs):
        assert set(r) == RECORD_FIELDS | NETWORK_FIELDS
        uav_sq = s["uav_pos_sq"][m]
        assert r["uav_pos_rms"] == pytest.approx(np.sqrt(uav_sq.mean()), rel=1e-12)
        assert r["uav_pos_rms"] == pytest.approx(r["pos_rms"], rel=1e-12)
        assert r["uav_pos_rms_worst"] == pytest.approx(max(np.sqrt(uav_sq[:, i].mean()) for i in range(N)), rel=1e-12)
        assert r["uav_nees"] == pytest.approx(s["uav_nees"][m].mean(), rel=1e-12)
        assert r["fused_pos_rms"] == pytest.approx(np.sqrt(s["fused_pos_sq"][m].mean()), rel=1e-12)
        assert r["fused_nees"] == pytest.approx(s["fused_nees"][m].mean(), rel=1e-12)
        assert r["disagreement_rms"] == pytest.approx(np.sqrt(s["disagreement_sq"][m].mean()), rel=1e-12)
        assert r["messages_delivered"] == int(h["delivered"][m, -1])
        assert r["delivery_rate"] == pytest.approx(h["delivered"][m, -1] / (T * N * (N - 1)), rel=1e-15)


def test_network_helpers_edge_cases():
    assert metrics.disagreement_sq(np.zeros((5, 1, 2))).tolist() == [0.0] * 5
    two = np.array([[[0.0, 0.0], [3.0, 4.0]]])
    assert metrics.disagreement_sq(two).tolist() == [25.0]
    assert metrics.delivery_rate(6, 3, 2) == 1.0 and metrics.delivery_rate(0, 3, 1) is None
    with pytest.raises(ValueError, match="n_steps must be >= 1, got 0"):
        metrics.delivery_rate(1, 0, 2)


def test_a_network_that_delivers_everything_is_the_fused_filter():
    """A finite but unreachable range: a networked World whose every message arrives, so each
    local filter is the fused one and the flights are the perfect network's: the per-UAV metrics
    equal the fused ones and the headline the perfect network's (to the rounding of a mean)."""
    spec = dict(horizon=40.0)
    every = run_episodes(EpisodeSpec("feedback", "paper-3uav", overrides={**spec, "comm_range": 1e12}), SEEDS, False)
    perfect = run_episodes(EpisodeSpec("feedback", "paper-3uav", overrides=spec), SEEDS, False)
    s, p = every["series"], perfect["series"]
    for i in range(3):
        np.testing.assert_allclose(s["uav_pos_sq"][..., i], s["fused_pos_sq"], rtol=1e-12)
        np.testing.assert_allclose(s["uav_nees"][..., i], s["fused_nees"], rtol=1e-9)
    np.testing.assert_array_equal(s["fused_pos_sq"], p["pos_sq"])
    np.testing.assert_allclose(s["pos_sq"], p["pos_sq"], rtol=1e-12)
    assert not s["disagreement_sq"].any()
    window = (0.0, 30.0)
    head = metrics.episode_headlines(s["pos_sq"], 1.0, window, ("pos_mean",))["pos_mean"]
    np.testing.assert_allclose(head, metrics.episode_headlines(p["pos_sq"], 1.0, window, ("pos_mean",))["pos_mean"])
    for r, q in zip(episode_records(every), episode_records(perfect)):
        assert r["delivery_rate"] == 1.0 and r["disagreement_rms"] == 0.0
        assert r["fused_pos_rms"] == q["pos_rms"] and r["uav_pos_rms"] == pytest.approx(q["pos_rms"], rel=1e-12)
        # every field a perfect network's record has means the same here
        for k in RECORD_FIELDS - {"nees_mean", "pos_rms", "vel_rms", "entropy_mean"}:
            assert r[k] == q[k], k


def test_a_perfect_network_keeps_its_series_and_records():
    res = run_episodes(EpisodeSpec("feedback", "paper-2uav", overrides={"horizon": 30.0}), SEEDS, False)
    assert set(res["series"]) == {*SERIES, *TRACK_SERIES, "reward"}
    assert all(set(r) == RECORD_FIELDS for r in episode_records(res))


# -- the tasks ---------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [2, 3, 4])
def test_comms_and_passive_tasks_build_with_the_rules_and_the_seed_split(n):
    comms, passive = tasks.get(f"comms-{n}"), tasks.get(f"passive-{n}")
    for t in (comms, passive):
        sc = scenarios.get(t.scenario, **t.scenario_overrides({"horizon": 50}))
        assert sc.n_uavs == n and sc.standoff == tasks.STANDOFF and sc.arrival_radius == tasks.ARRIVAL_RADIUS
        assert t.window == tasks.APPROACH_WINDOW and t.metric == tasks.HEADLINE
        assert t.seeds(3) == [200_000, 200_001, 200_002]
        with pytest.raises(ValueError, match="held-out evaluation range"):
            t.seeds(2, 199_999)
        assert f"| `{t.name}` | `{t.scenario} + " in tasks.markdown_table()
    sc = scenarios.get(comms.scenario, **comms.scenario_overrides())
    assert sc.networked and (sc.p_link, sc.comm_range, sc.comm_delay) == (
        tasks.COMMS_P_LINK,
        tasks.COMMS_RANGE,
        tasks.COMMS_DELAY,
    )
    sp = scenarios.get(passive.scenario, **passive.scenario_overrides())
    assert sp.sensor == "bearing_only" and not sp.networked
    # a short episode of each runs, with the network's records on the comms task only
    for t, net in ((comms, True), (passive, False)):
        res = run_episodes(EpisodeSpec("lgvf", t.scenario, overrides=t.scenario_overrides({"horizon": 20})), [7], False)
        assert ("delivery_rate" in episode_records(res)[0]) is net


# -- the degradation study ----------------------------------------------------------------------
def test_degradation_quick_run_writes_a_page_and_json_with_intervals(tmp_path, capsys):
    degradation_study.main(["--quick", "--out-dir", str(tmp_path)])
    page = (tmp_path / "degradation.md").read_text()
    data = json.loads((tmp_path / "degradation.json").read_text())
    q = degradation_study.QUICK
    assert data["command"].endswith(f"--quick --out-dir {tmp_path}") and data["episodes"] == q["episodes"]
    assert data["seeds"] == [tasks.EVAL_SEED0, tasks.EVAL_SEED0 + q["episodes"] - 1]
    assert set(data["ladders"]) == {"p_link", "comm_range"}
    for ladder, rungs in (("p_link", q["p_links"]), ("comm_range", q["comm_ranges"])):
        cells = data["ladders"][ladder]
        assert len(cells) == len(rungs)
        for cell in cells:
            assert set(cell["policies"]) == set(q["policies"])
            for s in cell["policies"].values():
                for key in ("headline", "fused_headline", "disagreement_rms"):
                    e = s[key]
                    assert e["lo"] <= e["mean"] <= e["hi"] and e["n"] == q["episodes"], (ladder, key)
                assert len(s["per_seed_headline"]) == q["episodes"] and 0.0 <= s["delivery_rate"] <= 1.0
                assert s["vs_perfect"]["diff"]["lo"] <= s["vs_perfect"]["diff"]["hi"]
    first, last = data["ladders"]["comm_range"][0], data["ladders"]["comm_range"][-1]
    assert first["value"] is None and first["overrides"] == {}  # inf as JSON null: the perfect rung
    assert first["policies"] == data["ladders"]["p_link"][0]["policies"]  # run once, shared
    for s in last["policies"].values():  # 5 km from starts 5.7 km apart: nothing gets through
        assert s["delivery_rate"] == 0.0 and s["disagreement_rms"]["mean"] > 0
    assert page.startswith("# Degradation over a lossy network")
    assert "95 % BCa bootstrap" in page and "| feedback |" in page and "| ∞ | 5 km |" in page
    assert "(reference)" in page


def test_degradation_refuses_bad_input():
    with pytest.raises(ValueError, match="p_link rung 1.5"):
        degradation_study.study(policies=("feedback",), episodes=2, p_links=(1.0, 1.5))
    with pytest.raises(ValueError, match="comm_range rung 0.0"):
        degradation_study.study(policies=("feedback",), episodes=2, comm_ranges=(0.0,))
    with pytest.raises(SystemExit):
        degradation_study.main(["--episodes", "1"])
