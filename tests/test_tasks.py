"""Benchmark tasks: the seed split, the learned-model refusal, the rule's margin."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from baselines import tasks
from baselines.evaluation import EpisodeSpec, episode_records, run_episodes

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
def test_scripted_laws_keep_the_keep_out_radius(task):
    """The rule is set below what feedback and LGVF really fly (feedback turns in to ~17.6 km)."""
    t = tasks.get(task)
    for pol in ("feedback", "lgvf"):
        res = run_episodes(
            EpisodeSpec(pol, t.scenario, overrides=t.scenario_overrides()), tasks.eval_seeds(3), record_tracks=False
        )
        recs = episode_records(res)
        assert not any(r["violation"] for r in recs), (pol, recs)
        assert min(r["min_range_m"] for r in recs) > tasks.STANDOFF + 2_000.0
