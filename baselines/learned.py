"""Learned policies behind the same Policy interface: ``ppo:<model.zip>``.

A model trained by ``training.train_ppo`` is one shared network mapping one UAV's
observation to its action. Its decision interval (the training ``action_repeat``) is read
from the ``<model>.json`` config saved beside the zip; the policy holds each decision for
that many simulation steps itself, so it runs on any scenario at ``action_repeat = 1``.

**Model zips are code.** An SB3 zip stores some of its entries (the policy class, the spaces,
schedules, buffers) as cloudpickle, and SB3's own ``PPO.load`` unpickles them, which runs
whatever the file's author put there. :func:`load_ppo` never unpickles: it reads the zip's
JSON, rebuilds every pickled entry it needs from plain fields (the policy class from an
allow-list, Box spaces from their shapes, constant schedules from their printed values) and
refuses a zip with pickled entries it does not know. The weights are loaded by SB3 with
``torch.load(weights_only=True)``. A ``vecnormalize*.pkl`` and a ``module:Class`` policy are
still trusted code: load only files you would run.
"""

from __future__ import annotations

import importlib
import json
import re
import zipfile
from pathlib import Path

import numpy as np

from uavtrack_env.observations import obs_dim, pad_observations

from .policy import Policy

#: Policy classes a zip may name, by the class name printed in its (unpickled) description.
POLICY_CLASSES = {
    "ActorCriticPolicy": "stable_baselines3.common.policies:ActorCriticPolicy",
    "MultiInputActorCriticPolicy": "stable_baselines3.common.policies:MultiInputActorCriticPolicy",
}
#: Features extractors a model's config JSON may name (``features_extractor`` key): a zip that
#: needs one stores it pickled inside ``policy_kwargs``, which is rebuilt from the config instead.
FEATURES_EXTRACTORS: dict[str, str] = {"partner_set": "training.extractor:PartnerSetExtractor"}
#: Pickled entries that only matter while a run is in memory: ``None`` lets SB3 rebuild them.
_RUNTIME_ONLY = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer",
                 "ep_success_buffer")


def _import(target: str):
    mod, name = target.split(":")
    return getattr(importlib.import_module(mod), name)


def _box(entry: dict, key: str, path):
    from gymnasium import spaces

    if "gymnasium.spaces.box.Box" not in entry.get(":type:", ""):
        raise ValueError(f"model {path}: {key} is a {entry.get(':type:')}, only Box spaces load without unpickling")
    shape = entry.get("_shape")
    shape = tuple(int(k) for k in (json.loads(shape) if isinstance(shape, str) else shape))
    # every uavtrack space is a Box on [-1, 1]; the weights fix the shape, not the bounds
    return spaces.Box(-1.0, 1.0, shape, np.dtype(entry.get("dtype", "float32")).type)


def _schedule(entry: dict, fallback, key: str, path):
    from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule

    m = re.fullmatch(r"ConstantSchedule\(val=([-+0-9.eE]+|inf|nan)\)", str(entry.get("value_schedule", "")))
    if m:
        return FloatSchedule(ConstantSchedule(float(m.group(1))))
    if fallback is not None:
        return FloatSchedule(float(fallback))
    raise ValueError(f"model {path}: {key} is not a constant schedule and its config gives no value")


def safe_custom_objects(path: str | Path) -> dict:
    """SB3 ``custom_objects`` replacing every pickled entry of the zip at ``path``.

    Raises ``ValueError`` for a file that is not an SB3 zip, for an unknown policy class or
    features extractor, and for any other pickled entry (it would run code to load it).
    """
    path = Path(path)
    try:
        with zipfile.ZipFile(path) as z:
            data = json.loads(z.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is not a Stable-Baselines3 model zip ({e})") from None
    cfg = model_config(path)
    out: dict = {}
    for key, entry in data.items():
        if not (isinstance(entry, dict) and ":serialized:" in entry):
            continue
        if key == "policy_class":
            name = re.search(r"<function (\w+)\.__init__", entry.get("__init__", ""))
            cls = name.group(1) if name else None
            if cls not in POLICY_CLASSES:
                raise ValueError(f"model {path}: policy class {cls!r} is not one uavtrack loads without "
                                 f"unpickling (known: {', '.join(POLICY_CLASSES)})")
            out[key] = _import(POLICY_CLASSES[cls])
        elif key in ("observation_space", "action_space"):
            out[key] = _box(entry, key, path)
        elif key == "lr_schedule":
            out[key] = _schedule(entry, cfg.get("learning_rate"), key, path)
        elif key == "clip_range":
            out[key] = _schedule(entry, cfg.get("clip_range"), key, path)
        elif key == "rollout_buffer_class":
            from stable_baselines3.common.buffers import RolloutBuffer

            out[key] = RolloutBuffer
        elif key == "policy_kwargs":
            out[key] = policy_kwargs_from_config(cfg, path)
        elif key in _RUNTIME_ONLY:
            out[key] = None
        else:
            raise ValueError(f"model {path}: entry {key!r} is pickled code that uavtrack will not run; "
                             "load it with stable_baselines3's own PPO.load only if you trust the file")
    return out


def policy_kwargs_from_config(cfg: dict, path=None) -> dict:
    """``policy_kwargs`` from a training config (``net_arch``, ``log_std_init``, ``features_extractor``)."""
    kw: dict = {}
    if "net_arch" in cfg:
        kw["net_arch"] = list(cfg["net_arch"])
    if "log_std_init" in cfg:
        kw["log_std_init"] = float(cfg["log_std_init"])
    name = cfg.get("features_extractor")
    if name:
        if name not in FEATURES_EXTRACTORS:
            raise ValueError(f"model {path}: features extractor {name!r} is unknown "
                             f"(known: {', '.join(FEATURES_EXTRACTORS) or 'none'})")
        kw["features_extractor_class"] = _import(FEATURES_EXTRACTORS[name])
        kw["features_extractor_kwargs"] = dict(cfg.get("features_extractor_kwargs", {}))
    if not kw:
        raise ValueError(f"model {path}: its policy_kwargs are pickled and no config JSON beside it rebuilds them")
    return kw


def load_ppo(path: str | Path, env=None, **kwargs):
    """``stable_baselines3.PPO.load`` without unpickling anything from the zip (see the module doc)."""
    from stable_baselines3 import PPO

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"PPO model file not found: {str(path)!r}")
    custom = {**safe_custom_objects(path), **kwargs.pop("custom_objects", {})}
    return PPO.load(path, env=env, device=kwargs.pop("device", "cpu"), custom_objects=custom, **kwargs)


def model_config(path: str | Path) -> dict:
    """The training config saved beside a model zip (``{}`` if there is none)."""
    p = Path(path)
    for cand in (p.with_suffix(".json"), p.parent / "config.json"):
        if cand.exists():
            return json.loads(cand.read_text())
    return {}


class PPOPolicy(Policy):
    """A Stable-Baselines3 PPO model as a team policy (decentralised: one call per UAV).

    Args:
        path: the model zip. ``sb3_model``: an in-memory model instead (evaluation callbacks).
        decision_interval: simulation steps per decision; default from the saved config,
            divided by the scenario's own ``action_repeat``.
        deterministic: use the mean action (default) or sample.

    A model trained on the padded observation (``max_partners = K`` in its config) flies any
    team of ``N <= K + 1`` UAVs: it takes the padded layout as given or pads the unpadded one
    (``observations.pad_observations``), so the env needs no ``max_partners`` of its own.
    """

    name = "ppo"
    uses_observations = True

    def __init__(self, scenario, model, path: str | None = None, sb3_model=None,
                 decision_interval: int | None = None, deterministic: bool = True):
        super().__init__(scenario, model)
        if sb3_model is None:
            if path is None:
                raise ValueError("PPOPolicy needs a model path (ppo:<model.zip>) or sb3_model")
            sb3_model = load_ppo(path)
        self.sb3 = sb3_model
        if decision_interval is None:
            trained = int(model_config(path).get("action_repeat", 1)) if path else 1
            decision_interval = max(1, trained // scenario.action_repeat)
        self.interval = int(decision_interval)
        self.deterministic = deterministic
        expected = self.sb3.observation_space.shape
        #: partner slots of the model's padded observation (None: the unpadded layout of one N), from
        #: its config, else its extractor, else the scenario's own layout
        self.max_partners = ((model_config(path).get("max_partners") if path else None)
                             or getattr(self.sb3.policy.features_extractor, "max_partners", None)
                             or getattr(scenario, "max_partners", None))
        N = scenario.n_uavs
        if self.max_partners is not None and N - 1 > self.max_partners:
            raise ValueError(f"model has max_partners={self.max_partners} partner slots: it flies teams of up to "
                             f"{self.max_partners + 1} UAVs, but scenario {scenario.name!r} has {N} UAVs")
        if expected != (obs_dim(N, self.max_partners),):
            raise ValueError(f"model expects observations of shape {expected}, but scenario "
                             f"{scenario.name!r} with {N} UAVs gives ({obs_dim(N, self.max_partners)},)")
        self._last = None
        self._calls = 0

    def reset(self, seed: int | None = None) -> None:
        """Forget the held action."""
        super().reset(seed)
        self._last, self._calls = None, 0

    def decide(self, team: dict, obs: np.ndarray | None) -> np.ndarray:
        """Re-decide every ``decision_interval`` calls, hold the action in between."""
        if obs is None:
            raise ValueError("PPOPolicy needs the observations (policy.uses_observations is True)")
        if self._last is None or self._last.shape[0] != obs.shape[0] or self._calls % self.interval == 0:
            if self.max_partners is not None and obs.shape[-1] == obs_dim(obs.shape[-2]):
                obs = pad_observations(obs, self.max_partners)
            B, N, d = obs.shape
            if (d,) != self.sb3.observation_space.shape:
                raise ValueError(f"observations of shape {obs.shape} for a model that expects "
                                 f"{self.sb3.observation_space.shape} per UAV")
            act, _ = self.sb3.predict(obs.reshape(B * N, d), deterministic=self.deterministic)
            self._last = np.asarray(act, dtype=np.float64).reshape(B, N, 2)
        else:
            self.held = True
        self._calls += 1
        return self._last
