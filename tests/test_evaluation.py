"""``baselines.evaluation``: Monte Carlo episodes, their records, and merged chunks.

Oracles: the recorded first episode's replay (``tracks``) recomputed with numpy (errors,
ranges, separations, the arrival corridor of docs/model.md §4.4, the two-UAV formation error by
``arccos``), the records recomputed by hand from the stored series (means, RMS over a window,
first crossings, counts of steps breaking a rule), and the same seeds run as one batch and as
chunks. Only public behaviour: the recording's internals are free to change.
"""

from __future__ import annotations

import math
from dataclasses import FrozenInstanceError

import numpy as np
import pytest

from baselines import evaluation
from baselines.evaluation import (
    SERIES,
    TRACK_SERIES,
    EpisodeSpec,
    Evaluation,
    episode_records,
    merge,
    run_episodes,
    summarise_episodes,
)
from uavtrack_env import scenarios

#: Two UAVs a few km from the target, pursuit closing on it: the standoff and arrival rules both
#: come into play within a minute (a 3 deg/s turn from 45 deg keeps the range above ``r0 - v t``)
CLOSE = {
    "uav_starts": ((0.0, 0.0), (0.0, -600.0)),
    "target_xy0": (4_000.0, 0.0),
    "horizon": 60.0,
    "p_detect": 0.8,
    "standoff": 1_500.0,
    "arrival_radius": 2_000.0,
    "arrival_slack": 0.0,
    "arrival_grace": 0.0,
    "arrival_closing": 1.0,
}


@pytest.fixture(scope="module")
def close_run():
    return run_episodes(EpisodeSpec("pursuit", "paper-2uav", overrides=CLOSE), [3, 4, 5])


def _hand_corridor(r0, t, sc):
    return np.maximum(
        sc.arrival_radius,
        (1 + sc.arrival_slack) * r0 - sc.arrival_closing * sc.v_cruise * np.maximum(t - sc.arrival_grace, 0.0),
    )


# -- EpisodeSpec -----------------------------------------------------------------------------
def test_spec_builds_the_preset_with_its_overrides():
    spec = EpisodeSpec("pursuit", "random-3uav", overrides={"p_detect": 0.5, "horizon": 20.0})
    sc = spec.build_scenario()
    assert (sc.name, sc.n_uavs, sc.p_detect, sc.horizon, sc.n_steps) == ("random-3uav", 3, 0.5, 20.0, 20)
    assert sc.start_jitter_xy == 2_000.0  # the preset's own fields stay
    assert spec.policy_params == {} and EpisodeSpec("a", "b").overrides == {}
    with pytest.raises(ValueError, match="p_detec"):
        EpisodeSpec("pursuit", "paper-2uav", overrides={"p_detec": 0.5}).build_scenario()


# -- run_episodes: the result ------------------------------------------------------------------
def test_result_holds_every_series_per_seed_and_the_scenario_numbers(close_run):
    res, sc = close_run, scenarios.get("paper-2uav", **CLOSE)
    T = sc.n_steps
    assert set(res["series"]) == {*SERIES, *TRACK_SERIES, "reward"}
    assert {k: v.shape for k, v in res["series"].items()} == {k: (3, T) for k in res["series"]}
    assert res["seeds"] == [3, 4, 5] and res["n_state"] == 4 and res["dt"] == 1.0
    assert (res["standoff"], res["arrival_radius"]) == (1_500.0, 2_000.0)
    assert res["latency_us"] > 0 and res["wall_s"] > 0
    tr = res["tracks"]
    assert {k: v.shape for k, v in tr.items()} == {
        "uav": (T + 1, 2, 2),
        "truth": (T + 1, 2),
        "estimate": (T + 1, 2),
        "cov": (T + 1, 2, 2),
    }
    # the replay starts where the scenario does
    np.testing.assert_array_equal(tr["uav"][0], CLOSE["uav_starts"])
    np.testing.assert_array_equal(tr["truth"][0], CLOSE["target_xy0"])
    assert "tracks" not in run_episodes(EpisodeSpec("pursuit", "paper-2uav", overrides=CLOSE), [3], record_tracks=False)


def test_series_of_the_first_episode_recomputed_from_its_tracks(close_run):
    """Episode 0's position error, ranges, separation, corridor excess and (two UAVs: one
    angle, optimal at 90 deg) formation error, from the stored replay with numpy."""
    s, tr, sc = close_run["series"], close_run["tracks"], scenarios.get("paper-2uav", **CLOSE)
    uav, truth, est = tr["uav"], tr["truth"], tr["estimate"]
    np.testing.assert_allclose(s["pos_sq"][0], ((est[1:] - truth[1:]) ** 2).sum(axis=1), rtol=1e-12)
    r = np.hypot(*(uav - truth[:, None, :]).transpose(2, 0, 1))  # (T+1, N)
    np.testing.assert_allclose(s["min_range"][0], r[1:].min(axis=1), rtol=1e-12)
    np.testing.assert_allclose(s["max_range"][0], r[1:].max(axis=1), rtol=1e-12)
    np.testing.assert_allclose(s["min_sep"][0], np.hypot(*(uav[1:, 0] - uav[1:, 1]).T), rtol=1e-12)
    t = np.arange(1, sc.n_steps + 1) * sc.dt
    excess = (r[1:] - _hand_corridor(r[0], t[:, None], sc)).max(axis=1)
    np.testing.assert_allclose(s["corridor_excess"][0], excess, rtol=1e-9, atol=1e-6)
    u = (uav[1:] - truth[1:, None, :]) / r[1:, :, None]
    angle = np.arccos(np.clip((u[:, 0] * u[:, 1]).sum(axis=1), -1, 1))
    np.testing.assert_allclose(s["form_err"][0], np.abs(angle - math.pi / 2), atol=1e-7)


def test_an_episode_longer_than_one_record_block_is_recorded_whole():
    """Past ``RECORD_BLOCK`` steps the series go on without a seam: the ranges from the replay."""
    T = evaluation.RECORD_BLOCK + 44
    res = run_episodes(EpisodeSpec("feedback", "paper-2uav", overrides={"horizon": float(T)}), [1, 2])
    s, tr = res["series"], res["tracks"]
    assert s["pos_sq"].shape == (2, T) and tr["uav"].shape == (T + 1, 2, 2)
    r = np.hypot(*(tr["uav"][1:] - tr["truth"][1:, None, :]).transpose(2, 0, 1))
    np.testing.assert_allclose(s["min_range"][0], r.min(axis=1), rtol=1e-12)
    np.testing.assert_allclose(s["pos_sq"][0], ((tr["estimate"][1:] - tr["truth"][1:]) ** 2).sum(axis=1), rtol=1e-12)
    # the track counters are cumulative: never decreasing, across the block boundary too
    for k in ("gated_scans", "track_reinits", "iterated_updates"):
        assert (np.diff(s[k], axis=1) >= 0).all(), k
    assert np.isfinite(s["entropy"]).all() and (s["crlb_pos"] > 0).all()


# -- episode_records -------------------------------------------------------------------------
def test_records_are_the_series_reduced_by_hand(close_run):
    s, dt = close_run["series"], close_run["dt"]
    window = (10.0, 40.0)
    recs = episode_records(close_run, window)
    assert [r["seed"] for r in recs] == [3, 4, 5]
    inwin = slice(10, 40)  # steps k at (k + 1) dt in (10, 40]
    for m, r in enumerate(recs):
        assert r["pos_rms"] == pytest.approx(math.sqrt(s["pos_sq"][m].mean()), rel=1e-12)
        assert r["vel_rms"] == pytest.approx(math.sqrt(s["vel_sq"][m].mean()), rel=1e-12)
        assert r["entropy_mean"] == pytest.approx(s["entropy"][m].mean(), rel=1e-12)
        assert r["nees_mean"] == pytest.approx(s["nees"][m].mean(), rel=1e-12)
        assert r["return"] == pytest.approx(s["reward"][m].sum(), rel=1e-12)
        assert r["pcrlb_rms"] == pytest.approx(math.sqrt(s["crlb_pos"][m, inwin].mean()), rel=1e-12)
        assert r["geometry_bound_rms"] == pytest.approx(math.sqrt(s["crlb_opt"][m, inwin].mean()), rel=1e-12)
        hit = np.flatnonzero(s["form_err"][m] < math.radians(5.0))
        assert r["formation_time"] == (None if len(hit) == 0 else (hit[0] + 1) * dt)
        assert r["min_range_m"] == s["min_range"][m].min() and r["min_separation_m"] == s["min_sep"][m].min()
        assert r["far_range_window_m"] == s["max_range"][m, 39] and r["far_range_end_m"] == s["max_range"][m, -1]
        assert r["gated_scans"] == s["gated_scans"][m, -1] and r["track_reinits"] == s["track_reinits"][m, -1]
        assert r["iterated_updates"] == s["iterated_updates"][m, -1]
        assert r["max_steps_since_detection"] == s["steps_since_detection"][m].max()
        assert r["inconsistent_frac"] == pytest.approx(np.mean(s["track_consistent"][m] == 0), abs=1e-15)


def test_rule_flags_against_a_hand_check_of_the_ranges(close_run):
    """Standoff: time with some UAV inside 1.5 km; arrival: the first time both are inside 2 km,
    and time outside the corridor ``max(R_a, r0 - v t)``. Each episode here breaks both."""
    s, dt = close_run["series"], close_run["dt"]
    for m, r in enumerate(episode_records(close_run)):
        inside = np.count_nonzero(s["min_range"][m] < 1_500.0) * dt
        outside = np.count_nonzero(s["corridor_excess"][m] > 0.0) * dt
        arrived = np.flatnonzero(s["max_range"][m] <= 2_000.0)
        assert r["time_inside_s"] == inside and r["standoff_violation"] == (inside > 0)
        assert r["time_outside_s"] == outside and r["arrival_violation"] == (outside > 0)
        assert r["arrival_time_s"] == (None if len(arrived) == 0 else (arrived[0] + 1) * dt)
        assert r["violation"] == (inside > 0 or outside > 0)
        assert 0 < inside < 60 and 0 < outside < 60 and r["arrival_time_s"] is not None  # a real test of both


def test_no_rule_no_violation():
    """Without a standoff or an arrival radius nothing is flagged, however close the UAVs fly."""
    over = {**CLOSE, "standoff": 0.0, "arrival_radius": 0.0}
    res = run_episodes(EpisodeSpec("pursuit", "paper-2uav", overrides=over), [3], record_tracks=False)
    (r,) = episode_records(res)
    assert r["min_range_m"] < 1_500.0  # the same close pass as above
    assert (r["time_inside_s"], r["time_outside_s"], r["arrival_time_s"]) == (0.0, 0.0, None)
    assert not (r["standoff_violation"] or r["arrival_violation"] or r["violation"])


def test_summarise_episodes_violation_rate_is_the_share_of_flagged_episodes():
    # random target starts within a few km: some pursuits pass over the target, some not within 1 km
    over = {**CLOSE, "target_jitter_xy": 3_000.0, "standoff": 1_000.0, "arrival_radius": 0.0}
    spec = EpisodeSpec("pursuit", "random-2uav", overrides=over)
    seeds = [0, 1, 2, 3]
    res = run_episodes(spec, seeds, record_tracks=False)
    summary = summarise_episodes(spec, seeds)
    assert summary["trials"] == 4
    flagged = [res["series"]["min_range"][m].min() < 1_000.0 for m in range(4)]
    assert 0 < sum(flagged) < 4
    assert summary["violation_rate"] == sum(flagged) / 4
    # the RMSE over the seeds at each step, averaged over the steps
    hand = np.sqrt(res["series"]["pos_sq"].mean(axis=0)).mean()
    assert summary["pos_rmse_mean"] == pytest.approx(hand, rel=1e-12)


# -- chunks: split and merged ------------------------------------------------------------------
def test_seeds_split_and_merged_equal_one_run():
    spec = EpisodeSpec("feedback", "random-2uav", overrides={"horizon": 30.0, "p_detect": 0.8, "standoff": 500.0})
    whole = run_episodes(spec, [7, 8, 9, 10])
    parts = [run_episodes(spec, [7, 8]), run_episodes(spec, [9]), run_episodes(spec, [10])]
    merged = merge(parts)
    assert merged["seeds"] == [7, 8, 9, 10]
    assert set(merged["series"]) == set(whole["series"])
    for k, v in whole["series"].items():
        np.testing.assert_array_equal(merged["series"][k], v, err_msg=k)
    for key in ("n_state", "dt", "standoff", "arrival_radius"):
        assert merged[key] == whole[key], key
    assert episode_records(merged) == episode_records(whole)
    # the replay is the first chunk's first episode, the first episode of the whole run too
    for k, v in whole["tracks"].items():
        np.testing.assert_array_equal(merged["tracks"][k], v, err_msg=k)
    # the times: wall times add up, the latency is the chunks' median
    assert merged["wall_s"] == pytest.approx(sum(p["wall_s"] for p in parts), rel=1e-12)
    assert merged["latency_us"] == pytest.approx(float(np.median([p["latency_us"] for p in parts])), rel=1e-12)


def test_merge_keeps_order_and_has_no_tracks_when_the_first_chunk_has_none():
    def chunk(seeds, value, **extra):
        return {
            "series": {"pos_sq": np.full((len(seeds), 3), value)},
            "seeds": seeds,
            "latency_us": value,
            "wall_s": 2.0 * value,
            "n_state": 4,
            "dt": 0.5,
            **extra,
        }

    merged = merge([chunk([1], 1.0), chunk([5, 6], 3.0, tracks={"uav": np.zeros(1)}), chunk([2], 10.0)])
    assert merged["seeds"] == [1, 5, 6, 2]
    np.testing.assert_array_equal(merged["series"]["pos_sq"][:, 0], [1.0, 3.0, 3.0, 10.0])
    assert (merged["latency_us"], merged["wall_s"], merged["dt"]) == (3.0, 28.0, 0.5)
    assert (merged["standoff"], merged["arrival_radius"]) == (0.0, 0.0)  # a result from before the rules
    assert "tracks" not in merged


# -- Evaluation ---------------------------------------------------------------------------------
def test_evaluation_reads_as_its_results_mapping():
    res = {"approach-2": {"feedback": {"seeds": [0]}}, "paper-2uav": {}}
    ev = Evaluation(res, wall_s=1.5)
    assert list(ev) == ["approach-2", "paper-2uav"] and len(ev) == 2 and "paper-2uav" in ev
    assert ev["approach-2"]["feedback"]["seeds"] == [0] and dict(ev.items()) == res
    assert "wall_s" not in ev and ev.wall_s == 1.5 and (ev.partial, ev.why) == (False, "")
    with pytest.raises(KeyError):
        ev["wall_s"]
    with pytest.raises(FrozenInstanceError):
        ev.partial = True
