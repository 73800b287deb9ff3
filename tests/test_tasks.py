"""Benchmark tasks: the seed split, the learned-model refusal, the rule's margin."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from baselines import tasks
from baselines.evaluation import EpisodeSpec, episode_records, run_episodes
from baselines.policy import Policy

SHIPPED = Path(__file__).resolve().parents[1] / "baselines" / "models" / "ppo_paper-2uav.zip"


def test_seed_ranges_never_overlap():
    r = [tasks.TRAIN_SEEDS, tasks.VALIDATION_SEEDS, tasks.EVAL_SEEDS]
    for i in range(3):
        for j in range(i):
            assert not set(r[i]) & set(r[j])
    assert tasks.EVAL_SEED0 in tasks.EVAL_SEEDS
    assert tasks.eval_seeds(3) == [200_000, 200_001, 200_002]
    for first, n in ((0, 5), (199_999, 2), (299_999, 2)):
        with pytest.raises(ValueError, match="held-out evaluation range"):
            tasks.eval_seeds(n, first)


def test_every_task_builds_with_its_rule():
    from uavtrack_env import scenarios

    assert {"approach-2", "approach-3", "approach-4", "approach-6", "maneuver-2", "random-4"} <= set(tasks.names())
    for t in tasks.TASKS.values():
        sc = scenarios.get(t.scenario, **t.scenario_overrides({"horizon": 100}))
        assert sc.standoff == tasks.STANDOFF and sc.horizon == 100
        assert (sc.arrival_radius, sc.arrival_slack, sc.arrival_grace, sc.arrival_closing) == (
            tasks.ARRIVAL_RADIUS,
            tasks.ARRIVAL_SLACK,
            tasks.ARRIVAL_GRACE,
            tasks.ARRIVAL_CLOSING,
        )
    assert scenarios.get("paper-2uav", **tasks.get("approach-6").scenario_overrides()).n_uavs == 6
    with pytest.raises(ValueError, match="unknown task 'aproach-2'; did you mean approach-2"):
        tasks.get("aproach-2")
    assert "| `approach-3` | `paper-3uav` |" in tasks.markdown_table()
    assert "| `approach-6` | `paper-2uav + n_uavs=6` |" in tasks.markdown_table()


def test_learned_model_refused_on_its_training_and_selection_seeds(tmp_path):
    cfg = json.loads(SHIPPED.with_suffix(".json").read_text())
    spec = f"ppo:{SHIPPED}"
    for s in (cfg["seed"], cfg["seed"] + cfg["num_envs"] - 1, cfg["eval_seed"], cfg["eval_seed"] + 19):
        with pytest.raises(ValueError, match="refusing to score it"):
            tasks.check_seeds(spec, [s])
    tasks.check_seeds(spec, [cfg["seed"] + cfg["num_envs"]])  # the first seed after its envs
    tasks.check_seeds(spec, tasks.eval_seeds(50))
    tasks.check_seeds("feedback", [0, 1])  # scripted: nothing to refuse
    bare = tmp_path / "nocard.zip"  # a model without a card: both training ranges are off limits
    shutil.copy(SHIPPED, bare)
    with pytest.raises(ValueError, match="refusing"):
        tasks.check_seeds(f"ppo:{bare}", [150_000])
    tasks.check_seeds(f"ppo:{bare}", [250_000])


@pytest.mark.parametrize("task", ["approach-3", "random-2"])
def test_scripted_laws_keep_both_rules(task):
    """The rules are set with a margin on what feedback and LGVF really fly (feedback turns in
    to ~17.6 km; its triangulating turn opens a range by up to 25 %)."""
    t = tasks.get(task)
    for pol in ("feedback", "lgvf"):
        res = run_episodes(
            EpisodeSpec(pol, t.scenario, overrides=t.scenario_overrides()), tasks.eval_seeds(3), record_tracks=False
        )
        recs = episode_records(res)
        assert not any(r["violation"] for r in recs), (pol, recs)
        assert min(r["min_range_m"] for r in recs) > tasks.STANDOFF + 2_000.0
        assert max(r["time_outside_s"] for r in recs) == 0.0
        assert all(r["far_range_end_m"] < 100e3 for r in recs)


def test_flying_away_breaks_the_arrival_rule_and_only_it():
    """A team that flies straight away from the target keeps the keep-out radius but leaves its
    corridor once it has opened its range by the slack."""
    t = tasks.get("approach-2")
    res = run_episodes(
        EpisodeSpec("tests.test_tasks:FlyAway", t.scenario, overrides=t.scenario_overrides()),
        tasks.eval_seeds(2),
        record_tracks=False,
    )
    for r in episode_records(res, t.window):
        assert r["arrival_violation"] and r["violation"] and not r["standoff_violation"]
        assert r["arrival_time_s"] is None and r["far_range_end_m"] > r["far_range_window_m"] > 150e3
        # outside from the time it has opened 0.35 * 113 km = 40 km (360 s at 110 m/s, after a
        # 60 s turn about that starts toward the target) to the horizon
        assert 1500 - 480 < r["time_outside_s"] < 1500 - 360


def test_rule_study_reproduces_the_margins():
    """The study behind the rule's numbers (docs/rule_study.json), at a small size: the laws keep
    inside the corridor, and its closing is below the slowest law's envelope."""
    from baselines import rule_study

    res = rule_study.study(3, first_seed=1000)
    for key, r in res.items():
        assert r["corridor_margin_km_min"] > 0, key
        assert r["kappa_max"] > tasks.ARRIVAL_CLOSING, key
        assert r["max_opening"] < 1 + tasks.ARRIVAL_SLACK, key
    with pytest.raises(ValueError, match="training-range seeds"):
        rule_study.study(2, first_seed=tasks.TRAIN_SEEDS.stop - 1)


class FlyAway(Policy):
    """Every UAV flies straight away from the estimate at cruise speed (a policy for the rule test)."""

    name = "fly_away"

    def decide(self, team, obs):
        """Heading away from the estimate."""
        d = team.uav_states[..., :2] - self.estimate_xy(team)[:, None, :]
        return self.command(team, np.arctan2(d[..., 1], d[..., 0]))
