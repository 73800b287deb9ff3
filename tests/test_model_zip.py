"""A model zip (``baselines.model_zip``) loads without running any pickled code in it, within size
bounds checked before anything is built, and predicts as SB3's own load does."""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import cloudpickle
import numpy as np
import pytest

import uavtrack_env
from baselines import make_policy
from baselines.model_zip import load_ppo, safe_custom_objects

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "baselines" / "models" / "ppo_paper-2uav.zip"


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


def test_a_zip_swapped_under_the_loader_never_runs_its_payload(tmp_path):
    """A second thread swaps the model file between the shipped zip and a crafted one as fast as
    it can while the loader loads it 40 times: the bytes are read once, so every load is either
    the benign model or a clear refusal, and the payload never runs."""
    import threading

    crafted, marker = _craft(tmp_path, "lr_schedule")
    crafted_data = crafted.read_bytes()
    benign = SHIPPED.read_bytes()
    target = tmp_path / "swapped.zip"
    target.write_bytes(benign)
    shutil.copy(SHIPPED.with_suffix(".json"), target.with_suffix(".json"))
    stop = threading.Event()

    def swap():
        tmp = tmp_path / "swap.tmp"
        while not stop.is_set():
            for blob in (crafted_data, benign):
                tmp.write_bytes(blob)
                os.replace(tmp, target)

    t = threading.Thread(target=swap, daemon=True)
    t.start()
    loaded = refused = 0
    try:
        for _ in range(40):
            try:
                load_ppo(target)
                loaded += 1
            except ValueError:
                refused += 1
    finally:
        stop.set()
        t.join()
    assert not marker.exists()
    assert loaded + refused == 40


def _bounded(code: str, limit_bytes: int = 1_500 * 2**20) -> subprocess.CompletedProcess:
    """Run ``code`` in a subprocess whose address space is capped (a regression fails, not the machine)."""
    pre = f"import resource; resource.setrlimit(resource.RLIMIT_AS, ({limit_bytes}, {limit_bytes}))\n"
    return subprocess.run([sys.executable, "-c", pre + code], capture_output=True, text=True, cwd=ROOT, timeout=120)


def test_size_bounds_refuse_before_building(tmp_path):
    """A zip entry that inflates to 1 GiB, a declared observation space of 3e9 entries, and a layer of
    4e8 units in the zip's plain-JSON policy_kwargs: each a clear refusal naming its bound, inside a 1.5 GB cap."""
    pytest.importorskip("stable_baselines3")  # the subprocess loads through SB3
    src = zipfile.ZipFile(SHIPPED)
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name in src.namelist():
            z.writestr(name, src.read(name))
        z.writestr("padding", b"\0" * 2**30)  # ~1 MB compressed
    shutil.copy(SHIPPED.with_suffix(".json"), bomb.with_suffix(".json"))
    data = json.loads(src.read("data"))
    data["observation_space"]["_shape"] = [3_000_000_000]
    wide_obs = tmp_path / "wide_obs.zip"
    with zipfile.ZipFile(wide_obs, "w") as z:
        for name in src.namelist():
            z.writestr(name, json.dumps(data) if name == "data" else src.read(name))
    shutil.copy(SHIPPED.with_suffix(".json"), wide_obs.with_suffix(".json"))
    data = json.loads(src.read("data"))
    data["policy_kwargs"]["net_arch"] = [400_000_000]  # the zip's own policy_kwargs, plain JSON
    wide_net = tmp_path / "wide_net.zip"
    with zipfile.ZipFile(wide_net, "w") as z:
        for name in src.namelist():
            z.writestr(name, json.dumps(data) if name == "data" else src.read(name))
    shutil.copy(SHIPPED.with_suffix(".json"), wide_net.with_suffix(".json"))
    for path, bound in (
        (bomb, "bound of an entry"),
        (wide_obs, "outside 1..10000 entries"),
        (wide_net, "at most 16 layers"),
    ):
        r = _bounded(
            "from baselines.model_zip import load_ppo\n"
            f"try:\n    load_ppo({str(path)!r})\nexcept ValueError as e:\n    print('REFUSED', e)\n"
        )
        assert r.returncode == 0 and "REFUSED" in r.stdout and bound in r.stdout, (path, r.stdout, r.stderr[-2000:])
