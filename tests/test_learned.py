"""The learned policies (``baselines.learned``): module:Class must be a Policy, a zip without its
card says what it assumes, and flying a model needs nothing of ``training``."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from tiny import skip_without_training_stack

import uavtrack_env
from baselines import make_policy, policy_class

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "baselines" / "models" / "ppo_paper-2uav.zip"


def test_module_class_must_be_a_policy():
    with pytest.raises(ValueError, match="not a subclass of baselines.Policy"):
        policy_class("numpy:ndarray")
    with pytest.raises(ValueError, match="not a subclass of baselines.Policy"):
        policy_class("math:pi")
    with pytest.raises(ValueError, match="cannot import module"):
        policy_class("no_such_module_xyz:Thing")
    with pytest.raises(ValueError, match="has no attribute"):
        policy_class("baselines.simple:Nope")


def test_a_zip_without_its_config_warns_with_the_interval_it_assumes(tmp_path):
    """No training config beside the zip: the policy still runs, and says that it assumed one
    decision per simulation step and how to give the right interval."""
    pytest.importorskip("stable_baselines3")  # inside pytest.warns a missing module would read as "did not warn"
    bare = tmp_path / "nocard.zip"
    shutil.copy(SHIPPED, bare)
    env = uavtrack_env.parallel_env("paper-2uav")
    with pytest.warns(UserWarning, match=r"no training config.*action_repeat 1.*decision_interval=N"):
        pol = make_policy(f"ppo:{bare}", env)
    assert pol.interval == 1
    with_card = make_policy(f"ppo:{SHIPPED}", env)
    assert with_card.interval == json.loads(SHIPPED.with_suffix(".json").read_text())["action_repeat"]


def test_loading_and_flying_a_partner_set_model_imports_nothing_of_training():
    """Inference sits below training: the shipped partner-set model loads, rebuilds its extractor
    and flies its fast path without ``training`` (its features extractor lives in baselines)."""
    skip_without_training_stack()  # a subprocess: its missing SB3 would read as a failure
    code = (
        "import sys, numpy as np, uavtrack_env\n"
        "from baselines import make_policy\n"
        "env = uavtrack_env.parallel_env('paper-3uav')\n"
        "pol = make_policy('ppo:ppo_general', env)\n"
        "fe = pol.sb3.policy.features_extractor\n"
        "print(type(fe).__module__, type(fe).__name__, pol.fast_actor is not None, fe.max_partners)\n"
        "print(sorted(m for m in sys.modules if m == 'training' or m.startswith('training.')))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    assert lines[-2] == "baselines.extractor PartnerSetExtractor True 5"
    assert lines[-1] == "[]"


def test_training_extractor_is_the_one_class():
    """``training.extractor`` (where older code and SB3's own pickles name it) is the same class."""
    import training.extractor
    from baselines.extractor import PartnerSetExtractor

    assert training.extractor.PartnerSetExtractor is PartnerSetExtractor
