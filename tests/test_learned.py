"""ppo:<zip> loads without running pickled code; module:Class must be a Policy."""

from __future__ import annotations

import base64
import json
import shutil
import zipfile
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

import uavtrack_env
from baselines import make_policy, policy_class
from baselines.learned import load_ppo, safe_custom_objects

SHIPPED = Path(__file__).resolve().parents[1] / "baselines" / "models" / "ppo_paper-2uav.zip"


class _Payload:
    """Unpickling this writes a marker file: proof that the zip's code ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (Path(self.marker).write_text, ("pwned",))


def _craft(tmp_path, key, extra_fields=None):
    """A copy of the shipped zip whose entry ``key`` is a pickle that writes a marker file."""
    marker = tmp_path / f"marker_{key}"
    src = zipfile.ZipFile(SHIPPED)
    data = json.loads(src.read("data"))
    entry = dict(data.get(key, {}))
    entry.update(extra_fields or {})
    entry[":serialized:"] = base64.b64encode(cloudpickle.dumps(_Payload(marker))).decode()
    data[key] = entry
    dst = tmp_path / f"crafted_{key}.zip"
    with zipfile.ZipFile(dst, "w") as z:
        for name in src.namelist():
            z.writestr(name, json.dumps(data) if name == "data" else src.read(name))
    shutil.copy(SHIPPED.with_suffix(".json"), dst.with_suffix(".json"))
    return dst, marker


@pytest.mark.parametrize("key", ["policy_class", "observation_space", "lr_schedule", "_last_obs", "ep_info_buffer"])
def test_crafted_zip_runs_no_code(tmp_path, key):
    path, marker = _craft(tmp_path, key)
    # the oracle: SB3's own loader runs the payload (so this test can fail)
    from stable_baselines3 import PPO

    try:
        PPO.load(path, device="cpu")
    except Exception:
        pass
    assert marker.exists(), "the crafted payload should run under a plain PPO.load"
    marker.unlink()
    env = uavtrack_env.parallel_env("paper-2uav")
    pol = make_policy(f"ppo:{path}", env)
    obs, infos = env.reset(seed=0)
    pol.reset(0)
    pol.act(obs, infos)
    assert not marker.exists()


def test_unknown_pickled_entry_is_refused(tmp_path):
    path, marker = _craft(tmp_path, "evil_hook")
    with pytest.raises(ValueError, match="evil_hook.*pickled code"):
        load_ppo(path)
    assert not marker.exists()


def test_unknown_policy_class_is_refused(tmp_path):
    path, _ = _craft(tmp_path, "policy_class", {"__init__": "<function Sneaky.__init__ at 0x1>"})
    with pytest.raises(ValueError, match="policy class 'Sneaky'"):
        load_ppo(path)


def test_not_a_zip_is_a_clear_error(tmp_path):
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"")
    with pytest.raises(ValueError, match="not a Stable-Baselines3 model zip"):
        safe_custom_objects(bad)
    with pytest.raises(ValueError, match="not found"):
        load_ppo(tmp_path / "missing.zip")


def test_safe_load_predicts_like_sb3():
    from stable_baselines3 import PPO

    ref = PPO.load(SHIPPED, device="cpu")  # the shipped model is ours: trusted here, as the oracle
    safe = load_ppo(SHIPPED)
    obs = np.random.default_rng(0).uniform(-1, 1, (64, 11)).astype(np.float32)
    np.testing.assert_array_equal(ref.predict(obs, deterministic=True)[0], safe.predict(obs, deterministic=True)[0])
    assert safe.observation_space == ref.observation_space and safe.action_space == ref.action_space


def test_module_class_must_be_a_policy():
    with pytest.raises(ValueError, match="not a subclass of baselines.Policy"):
        policy_class("numpy:ndarray")
    with pytest.raises(ValueError, match="not a subclass of baselines.Policy"):
        policy_class("math:pi")
    with pytest.raises(ValueError, match="cannot import module"):
        policy_class("no_such_module_xyz:Thing")
    with pytest.raises(ValueError, match="has no attribute"):
        policy_class("baselines.simple:Nope")
