"""Policy specs (``baselines.specs``): the table of ``<kind>:`` prefixes is the one place a kind
is registered, and each kind's entries resolve; ``benchmarl:<run>`` is refused clearly where
BenchMARL is missing, and its card's seeds are refused by the seed split like a ``ppo:`` model's."""

from __future__ import annotations

import importlib.util
import json

import pytest

from baselines import leaderboard, policy_class, specs, tasks
from baselines.learned import LearnedPolicy

HAS_BENCHMARL = importlib.util.find_spec("benchmarl") is not None


def _run(tmp_path, used=((5, 8),)):
    """A folder laid out as ``training.benchmarl_train`` leaves it (card and policy file), no network."""
    folder = tmp_path / "mappo_approach_3"
    folder.mkdir()
    card = {"used_seeds": [list(r) for r in used], "n_uavs": 3, "action_repeat": 1, "obs_dim": 14}
    (folder / "uavtrack_card.json").write_text(json.dumps(card))
    (folder / "policy.pt").write_bytes(b"not read before the libraries are there")
    return folder


def test_every_kind_is_one_table_entry_that_resolves():
    assert list(specs.SPEC_KINDS) == ["ppo", "rllib", "benchmarl"]
    for kind in specs.SPEC_KINDS.values():
        assert issubclass(kind.resolve(kind.policy), LearnedPolicy), kind.prefix
        for target in (kind.check, kind.used_seeds):
            assert target is None or callable(kind.resolve(target)), (kind.prefix, target)
    kind, path = specs.spec_kind("benchmarl:runs/benchmarl/mappo_x")
    assert (kind.prefix, path) == ("benchmarl", "runs/benchmarl/mappo_x")
    assert specs.spec_kind("ppo:a/b.zip")[1] == "a/b.zip"
    # a registry name and a module:Class are no kind (a module named like no prefix)
    assert specs.spec_kind("feedback") is None and specs.spec_kind("mypkg.mod:MyPolicy") is None
    assert specs.kinds_text() == "ppo:<model.zip>, rllib:<checkpoint>, benchmarl:<run folder or checkpoint>"
    assert "benchmarl:<run folder or checkpoint>" in " ".join(leaderboard.build_parser().format_help().split())


def test_a_kind_gets_a_short_label_and_the_path_as_its_parameter():
    assert specs.policy_label("benchmarl:runs/benchmarl/mappo_x[deterministic=false]") == (
        "benchmarl:mappo_x[deterministic=false]"
    )
    labels = specs.unique_labels(["benchmarl:a/run", "benchmarl:b/run"])
    assert list(labels.values()) == ["benchmarl:a/run", "benchmarl:b/run"]


def test_a_benchmarl_run_is_refused_with_the_reason_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="no BenchMARL run of training.benchmarl_train at '.*nowhere'"):
        policy_class(f"benchmarl:{tmp_path / 'nowhere'}")
    folder = _run(tmp_path)
    (folder / "policy.pt").unlink()
    with pytest.raises(ValueError, match="has no policy.pt"):
        policy_class(f"benchmarl:{folder}")


def test_a_benchmarl_spec_may_name_the_trainers_out_folder_of_one_run(tmp_path):
    from baselines.learned_benchmarl import run_folder

    folder = _run(tmp_path)
    assert run_folder(tmp_path) == folder  # the README's `benchmarl:runs/mappo`
    assert run_folder(folder / "checkpoints" / "checkpoint_160.pt") == folder
    second = tmp_path / "mappo_approach_3_again"
    second.mkdir()
    (second / "uavtrack_card.json").write_text((folder / "uavtrack_card.json").read_text())
    with pytest.raises(
        ValueError, match=r"holds 2 BenchMARL runs \(mappo_approach_3, mappo_approach_3_again\): name one"
    ):
        run_folder(tmp_path)


@pytest.mark.skipif(HAS_BENCHMARL, reason="BenchMARL is installed here (its venv runs the real round trip)")
def test_benchmarl_spec_says_what_to_install_where_benchmarl_is_missing(tmp_path, monkeypatch):
    folder = _run(tmp_path)
    with pytest.raises(
        ValueError, match=r"benchmarl: policies need BenchMARL and TorchRL: pip install -e '\.\[benchmarl\]'"
    ):
        policy_class(f"benchmarl:{folder}")
    monkeypatch.setattr(leaderboard, "run_units", lambda *a, **k: pytest.fail("work started"))
    argv = ["--task", "approach-3", "--episodes", "2", "--no-progress", "--out", str(tmp_path / "o")]
    with pytest.raises(ValueError, match=r"policy 'benchmarl:.*' cannot run scenario .*\[benchmarl\]"):
        leaderboard.main([*argv, "--policies", "feedback", f"benchmarl:{folder}"])


def test_the_seed_split_reads_a_benchmarl_runs_card(tmp_path):
    folder = _run(tmp_path, used=((5, 8), (20, 21)))
    spec = f"benchmarl:{folder}"
    assert tasks.used_seeds(spec) == [range(5, 9), range(20, 22)]
    with pytest.raises(ValueError, match=r"used seeds 5…8 in training or model selection .* seeds 6…8"):
        tasks.check_seeds(spec, range(6, 12))
    with pytest.raises(ValueError, match=r"used seeds 20…21 .* seeds 21…21"):
        tasks.check_seeds(spec, [9, 21])
    tasks.check_seeds(spec, tasks.eval_seeds(3))  # the held-out seeds: accepted
    tasks.check_seeds(spec, [4, 9, 19, 22])  # around the ranges, not in them
