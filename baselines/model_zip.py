"""Loading a Stable-Baselines3 model zip without unpickling anything in it (``ppo:<model.zip>``).

**Model zips are code.** An SB3 zip stores some of its entries (the policy class, the spaces,
schedules, buffers) as cloudpickle, and SB3's own ``PPO.load`` unpickles them, which runs
whatever the file's author put there. :func:`load_ppo` never unpickles: it reads the zip's
JSON, rebuilds every pickled entry it needs from plain fields (the policy class from an
allow-list, Box spaces from their shapes, constant schedules from their printed values) and
refuses a zip with pickled entries it does not know. The weights are loaded by SB3 with
``torch.load(weights_only=True)``. A ``vecnormalize*.pkl`` and a ``module:Class`` policy are
still trusted code: load only files you would run.

The training config saved beside a zip (``<model>.json`` or ``config.json``,
:func:`model_config`) is the model's card: its layout, decision interval and the seeds it
trained on (:func:`used_seeds`).
"""

from __future__ import annotations

import importlib
import io
import json
import pickle
import re
import zipfile
from pathlib import Path

import numpy as np

#: Policy classes a zip may name, by the class name printed in its (unpickled) description.
POLICY_CLASSES = {
    "ActorCriticPolicy": "stable_baselines3.common.policies:ActorCriticPolicy",
    "MultiInputActorCriticPolicy": "stable_baselines3.common.policies:MultiInputActorCriticPolicy",
}
#: Features extractors a model's config JSON may name (``features_extractor`` key): a zip that
#: needs one stores it pickled inside ``policy_kwargs``, which is rebuilt from the config instead.
FEATURES_EXTRACTORS: dict[str, str] = {"partner_set": "baselines.extractor:PartnerSetExtractor"}
#: Size bounds checked before anything is built (a model of ours is ~300 KB, its largest layer 64
#: wide): a larger file, a zip entry that inflates beyond its bound, a declared space or layer
#: beyond these is refused with the bound in the message, so a crafted file cannot make the
#: loader allocate gigabytes first.
MAX_MODEL_BYTES = 64 * 2**20
MAX_ENTRY_BYTES = 64 * 2**20
MAX_SPACE_SIZE = 10_000
MAX_LAYER_WIDTH = 4096
MAX_LAYERS = 16
#: Pickled entries that only matter while a run is in memory: ``None`` lets SB3 rebuild them.
_RUNTIME_ONLY = ("_last_obs", "_last_episode_starts", "_last_original_obs", "ep_info_buffer", "ep_success_buffer")


def _import(target: str):
    mod, name = target.split(":")
    return getattr(importlib.import_module(mod), name)


def _box(entry: dict, key: str, path):
    from gymnasium import spaces

    if "gymnasium.spaces.box.Box" not in entry.get(":type:", ""):
        raise ValueError(f"model {path}: {key} is a {entry.get(':type:')}, only Box spaces load without unpickling")
    shape = entry.get("_shape")
    try:
        shape = tuple(int(k) for k in (json.loads(shape) if isinstance(shape, str) else shape))
    except (TypeError, ValueError, json.JSONDecodeError):
        raise ValueError(f"model {path}: {key} has no readable shape ({shape!r})") from None
    size = int(np.prod(shape, dtype=np.float64)) if shape else 1
    if not shape or min(shape) < 1 or size > MAX_SPACE_SIZE:
        raise ValueError(f"model {path}: {key} declares shape {shape}, outside 1..{MAX_SPACE_SIZE} entries")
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


def read_model_bytes(path: str | Path) -> bytes:
    """The model file's bytes, read once (every later step reads this buffer, so a file swapped
    under the loader cannot reach it), after the size bounds: the file, and each entry's inflated
    size as its zip header declares it (``zipfile`` never inflates past that)."""
    path = Path(path)
    size = path.stat().st_size
    if size > MAX_MODEL_BYTES:
        raise ValueError(f"model {path}: {size} bytes, more than the {MAX_MODEL_BYTES}-byte bound of a model file")
    with open(path, "rb") as f:
        data = f.read(MAX_MODEL_BYTES + 1)
    if len(data) > MAX_MODEL_BYTES:
        raise ValueError(f"model {path}: more than the {MAX_MODEL_BYTES}-byte bound of a model file")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            infos = z.infolist()
    except zipfile.BadZipFile as e:
        raise ValueError(f"{path} is not a Stable-Baselines3 model zip ({e})") from None
    for info in infos:
        if info.file_size > MAX_ENTRY_BYTES:
            raise ValueError(
                f"model {path}: entry {info.filename!r} inflates to {info.file_size} bytes, more than the "
                f"{MAX_ENTRY_BYTES}-byte bound of an entry"
            )
    if sum(i.file_size for i in infos) > 4 * MAX_ENTRY_BYTES:
        raise ValueError(f"model {path}: its entries inflate to more than {4 * MAX_ENTRY_BYTES} bytes together")
    return data


def safe_custom_objects(path: str | Path, data: bytes | None = None) -> dict:
    """SB3 ``custom_objects`` replacing every pickled entry of the zip at ``path``.

    ``data``: the file's bytes as :func:`read_model_bytes` returned them (read here if not given).
    Raises ``ValueError`` for a file that is not an SB3 zip or breaks a size bound, for an
    unknown policy class or features extractor, and for any other pickled entry (it would run
    code to load it).
    """
    path = Path(path)
    blob = read_model_bytes(path) if data is None else data
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as z:
            data = json.loads(z.read("data"))
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path} is not a Stable-Baselines3 model zip ({e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path} is not a Stable-Baselines3 model zip (its data is not a mapping)")
    cfg = model_config(path)
    out: dict = {}
    plain = data.get("policy_kwargs")
    if isinstance(plain, dict) and ":serialized:" not in plain and "net_arch" in plain:
        check_net_arch(plain["net_arch"], path)  # plain JSON, built as written: bound it too
    for key, entry in data.items():
        if not (isinstance(entry, dict) and ":serialized:" in entry):
            continue
        if key == "policy_class":
            name = re.search(r"<function (\w+)\.__init__", entry.get("__init__", ""))
            cls = name.group(1) if name else None
            if cls not in POLICY_CLASSES:
                raise ValueError(
                    f"model {path}: policy class {cls!r} is not one uavtrack loads without "
                    f"unpickling (known: {', '.join(POLICY_CLASSES)})"
                )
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
            raise ValueError(
                f"model {path}: entry {key!r} is pickled code that uavtrack will not run; "
                "load it with stable_baselines3's own PPO.load only if you trust the file"
            )
    return out


def check_net_arch(arch, path=None):
    """``arch`` (a list of widths, or SB3's ``{"pi": [...], "vf": [...]}``) if every layer is within
    the bounds (:data:`MAX_LAYERS` layers of 1..:data:`MAX_LAYER_WIDTH` units), else ``ValueError``."""
    lists = list(arch.values()) if isinstance(arch, dict) and set(arch) <= {"pi", "vf"} else [arch]
    for widths in lists:
        if (
            not isinstance(widths, list)
            or len(widths) > MAX_LAYERS
            or not all(isinstance(w, int) and not isinstance(w, bool) and 1 <= w <= MAX_LAYER_WIDTH for w in widths)
        ):
            raise ValueError(
                f"model {path}: net_arch {str(arch)[:80]} must be at most {MAX_LAYERS} layers of "
                f"1..{MAX_LAYER_WIDTH} units"
            )
    return arch


def policy_kwargs_from_config(cfg: dict, path=None) -> dict:
    """``policy_kwargs`` from a training config (``net_arch``, ``log_std_init``, ``features_extractor``)."""
    kw: dict = {}
    if "net_arch" in cfg:
        kw["net_arch"] = list(check_net_arch(cfg["net_arch"], path))
    if "log_std_init" in cfg:
        kw["log_std_init"] = float(cfg["log_std_init"])
    name = cfg.get("features_extractor")
    if name:
        if name not in FEATURES_EXTRACTORS:
            raise ValueError(
                f"model {path}: features extractor {name!r} is unknown "
                f"(known: {', '.join(FEATURES_EXTRACTORS) or 'none'})"
            )
        kw["features_extractor_class"] = _import(FEATURES_EXTRACTORS[name])
        fx = cfg.get("features_extractor_kwargs", {})
        if not isinstance(fx, dict) or not all(
            isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_LAYER_WIDTH for v in fx.values()
        ):
            raise ValueError(
                f"model {path}: features_extractor_kwargs {str(fx)[:80]} must be integers in 1..{MAX_LAYER_WIDTH}"
            )
        kw["features_extractor_kwargs"] = dict(fx)
    if not kw:
        raise ValueError(f"model {path}: its policy_kwargs are pickled and no config JSON beside it rebuilds them")
    return kw


#: Where the shipped models live: ``ppo:<name>`` finds ``<name>.zip`` here when no such file is local.
SHIPPED_MODELS = Path(__file__).parent / "models"


def resolve_model(path: str | Path) -> Path:
    """The model zip ``path`` names: the file itself, else ``path`` + ``.zip``, else (for a bare
    name such as ``ppo_general``) the shipped model of that name; unchanged if none exists.

    A file under the working directory always wins over a shipped model of the same name.
    """
    p = Path(path)
    candidates = [p, p.with_name(p.name + ".zip")] if p.name else [p]
    if len(p.parts) == 1:
        candidates += [SHIPPED_MODELS / p.name, SHIPPED_MODELS / (p.name + ".zip")]
    return next((c for c in candidates if c.is_file()), p)


def load_ppo(path: str | Path, env=None, **kwargs):
    """``stable_baselines3.PPO.load`` without unpickling anything from the zip (see the module doc);
    ``path`` as :func:`resolve_model` reads it."""
    path = resolve_model(path)
    if not path.is_file():
        shipped = ", ".join(sorted(z.stem for z in SHIPPED_MODELS.glob("*.zip")))
        raise ValueError(f"PPO model file not found: {str(path)!r} (shipped models, by name: {shipped})")
    from stable_baselines3 import PPO

    data = read_model_bytes(path)  # once: the checks and the load see the same bytes
    custom = {**safe_custom_objects(path, data), **kwargs.pop("custom_objects", {})}
    try:
        return PPO.load(io.BytesIO(data), env=env, device=kwargs.pop("device", "cpu"), custom_objects=custom, **kwargs)
    except (pickle.UnpicklingError, KeyError, EOFError, RuntimeError, zipfile.BadZipFile, MemoryError) as e:
        raise ValueError(f"model {path} does not load: {type(e).__name__}: {str(e)[:200]}") from None


def model_config(path: str | Path) -> dict:
    """The training config saved beside a model zip (``{}`` if there is none)."""
    p = resolve_model(path)
    for cand in (p.with_suffix(".json"), p.parent / "config.json"):
        if cand.exists():
            return json.loads(cand.read_text())
    return {}


def used_seeds(path: str | Path) -> list[range] | None:
    """The seed ranges the model's card says it used, ``None`` for a model without a card.

    ``seed … seed + num_envs - 1`` (the training envs' seeds; later episodes continue those
    streams) and ``eval_seed … eval_seed + eval_episodes - 1`` (best-model selection) from the
    config JSON beside the zip.
    """
    cfg = model_config(Path(path))
    if not cfg:
        return None
    out = [range(int(cfg.get("seed", 0)), int(cfg.get("seed", 0)) + int(cfg.get("num_envs", 1)))]
    if "eval_seed" in cfg:
        out.append(range(int(cfg["eval_seed"]), int(cfg["eval_seed"]) + int(cfg.get("eval_episodes", 1))))
    return out
