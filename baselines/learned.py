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

**Fast deterministic path.** SB3's ``predict`` costs a few hundred µs per call on a handful of
rows (tensor conversion, distribution objects, torch dispatch). For the deterministic action of
the architectures uavtrack trains (a flatten or ``partner_set`` features extractor, a Linear /
Tanh / ReLU policy MLP, a Gaussian mean head) :class:`FastActor` recomputes the same mean in
float32 numba kernels from weights copied once, equal to ``predict``'s up to float32 rounding
(not bit for bit: the sums run in another order); any other architecture, and sampling, still
go through ``predict``.
"""

from __future__ import annotations

import importlib
import io
import json
import pickle
import re
import warnings
import zipfile
from pathlib import Path

import numpy as np
from numba import njit

from uavtrack_env.observations import OWN_DIM, PARTNER_DIM, obs_dim, pad_observations
from uavtrack_env.team import TeamPicture

from .policy import Policy

#: Policy classes a zip may name, by the class name printed in its (unpickled) description.
POLICY_CLASSES = {
    "ActorCriticPolicy": "stable_baselines3.common.policies:ActorCriticPolicy",
    "MultiInputActorCriticPolicy": "stable_baselines3.common.policies:MultiInputActorCriticPolicy",
}
#: Features extractors a model's config JSON may name (``features_extractor`` key): a zip that
#: needs one stores it pickled inside ``policy_kwargs``, which is rebuilt from the config instead.
FEATURES_EXTRACTORS: dict[str, str] = {"partner_set": "training.extractor:PartnerSetExtractor"}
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


#: torch activation modules the kernel knows, by class name -> its code in the layer table
_ACTIVATIONS = {"Tanh": 1, "ReLU": 2}


def _layer_table(seq):
    """An ``nn.Sequential`` of Linear layers, each optionally followed by one known activation,
    packed for :func:`_dense_chain`: ``(params, meta)`` with meta rows ``(n_in, n_out,
    activation, offset)`` and, at ``offset``, ``W^T`` (n_in x n_out) then the bias. ``None`` for
    any other module, so that the caller falls back to SB3 rather than guess."""
    from torch import nn

    if type(seq) is not nn.Sequential:
        return None
    layers = []
    for m in seq:
        if type(m) is nn.Linear:
            w = m.weight.detach().cpu().numpy().astype(np.float32)
            b = (
                m.bias.detach().cpu().numpy().astype(np.float32)
                if m.bias is not None
                else np.zeros(w.shape[0], np.float32)
            )
            layers.append([w, b, 0])
        elif (
            type(m).__module__.startswith("torch.nn")
            and type(m).__name__ in _ACTIVATIONS
            and layers
            and layers[-1][2] == 0
        ):
            layers[-1][2] = _ACTIVATIONS[type(m).__name__]
        else:
            return None
    params, meta, off = [], [], 0
    for w, b, act in layers:
        n_out, n_in = w.shape
        params += [np.ascontiguousarray(w.T).ravel(), b]
        meta.append((n_in, n_out, act, off))
        off += n_in * n_out + n_out
    return (np.concatenate(params) if params else np.zeros(0, np.float32)), np.array(meta, np.int64).reshape(-1, 4)


@njit(cache=True, inline="always")
def _tanh(x):
    """float32 tanh as the ratio of two polynomials (Eigen's and MLAS's fit; within ~5e-7 of
    tanh): plain arithmetic, so a loop over it vectorises, where libm's ``tanhf`` is a scalar
    call (three quarters of the forward's time at N = 4)."""
    x = min(max(x, np.float32(-7.9053111)), np.float32(7.9053111))
    x2 = x * x
    p = x2 * np.float32(-2.76076847742355e-16) + np.float32(2.00018790482477e-13)
    p = x2 * p + np.float32(-8.60467152213735e-11)
    p = x2 * p + np.float32(5.12229709037114e-08)
    p = x2 * p + np.float32(1.48572235717979e-05)
    p = x2 * p + np.float32(6.37261928875436e-04)
    p = x2 * p + np.float32(4.89352455891786e-03)
    q = x2 * np.float32(1.19825839466702e-06) + np.float32(1.18534705686654e-04)
    q = x2 * q + np.float32(2.26843463243900e-03)
    q = x2 * q + np.float32(4.89352518554385e-03)
    return x * p / q


@njit(cache=True)
def _dense_chain(x, params, meta):
    """``(M, n)`` float32 rows through the packed layers of :func:`_layer_table`."""
    h = x
    for layer in range(meta.shape[0]):
        n_in, n_out, act, off = meta[layer, 0], meta[layer, 1], meta[layer, 2], meta[layer, 3]
        out = np.empty((h.shape[0], n_out), np.float32)
        w = params[off : off + n_in * n_out].reshape(n_in, n_out)
        b = params[off + n_in * n_out : off + n_in * n_out + n_out]
        for m in range(h.shape[0]):
            acc = b.copy()  # a local row: the loop over j vectorises (no aliasing with out)
            for i in range(n_in):
                v = h[m, i]
                for j in range(n_out):
                    acc[j] += v * w[i, j]
            if act == 1:
                for j in range(n_out):
                    acc[j] = _tanh(acc[j])
            elif act == 2:
                for j in range(n_out):
                    acc[j] = max(acc[j], np.float32(0.0))
            out[m] = acc
        h = out
    return h


@njit(cache=True)
def _partner_set(x, K, params, meta):
    """``training.extractor.PartnerSetExtractor.forward`` on ``(M, 8 + 4K)`` float32 rows: the
    encoder runs on the present slots only (absent ones, whatever they hold, never enter)."""
    M = x.shape[0]
    flags = OWN_DIM + PARTNER_DIM * K
    H = meta[meta.shape[0] - 1, 1]
    n = 0
    for m in range(M):
        for k in range(K):
            if x[m, flags + k] > 0.5:
                n += 1
    blocks = np.empty((n, PARTNER_DIM), np.float32)
    n = 0
    for m in range(M):
        for k in range(K):
            if x[m, flags + k] > 0.5:
                for c in range(PARTNER_DIM):
                    blocks[n, c] = x[m, OWN_DIM + PARTNER_DIM * k + c]
                n += 1
    h = _dense_chain(blocks, params, meta)
    feat = np.empty((M, OWN_DIM + 2 * H + 1), np.float32)
    n = 0
    for m in range(M):
        for c in range(OWN_DIM):
            feat[m, c] = x[m, c]
        count = 0
        for j in range(H):
            feat[m, OWN_DIM + j] = 0.0
            feat[m, OWN_DIM + H + j] = -np.inf
        for k in range(K):  # slot order, as torch's sum over the slot axis
            if x[m, flags + k] > 0.5:
                for j in range(H):
                    feat[m, OWN_DIM + j] += h[n, j]
                    feat[m, OWN_DIM + H + j] = max(feat[m, OWN_DIM + H + j], h[n, j])
                n += 1
                count += 1
        for j in range(H):
            feat[m, OWN_DIM + j] /= np.float32(max(count, 1))
            if count == 0:  # a lone UAV: no partner to pool
                feat[m, OWN_DIM + H + j] = 0.0
        feat[m, OWN_DIM + 2 * H] = np.float32(count) / np.float32(K)
    return feat


@njit(cache=True)
def _clipped(a, low, high):
    for m in range(a.shape[0]):
        for j in range(a.shape[1]):
            a[m, j] = min(max(a[m, j], low[j]), high[j])
    return a


class FastActor:
    """The deterministic action of an SB3 ``ActorCriticPolicy`` without torch (numba kernels).

    ``features -> mlp_extractor.policy_net -> action_net`` in float32, then clipped to the Box
    action space's bounds as SB3's ``predict`` does when ``squash_output`` is off. The weights
    are copied when the actor is built: a model trained further afterwards needs a new actor.
    Build with :meth:`from_sb3`, which returns ``None`` for an architecture it does not
    reproduce exactly.
    """

    def __init__(self, partners: int, partner_table, table, low, high, obs_dim_: int):
        self.partners = int(partners)  # K of the partner-set extractor; 0: a flatten extractor
        self.partner_table = partner_table
        self.table = table
        self.low, self.high = low, high
        self.obs_dim = int(obs_dim_)

    @classmethod
    def from_sb3(cls, policy) -> FastActor | None:
        """The actor for an SB3 policy object, or ``None`` if its architecture is not one it knows."""
        from gymnasium import spaces
        from stable_baselines3.common.distributions import DiagGaussianDistribution
        from stable_baselines3.common.policies import ActorCriticPolicy
        from stable_baselines3.common.torch_layers import FlattenExtractor, MlpExtractor
        from torch import nn

        # exact types only: a subclass may override any step of the forward pass
        if type(policy) is not ActorCriticPolicy or policy.squash_output:
            return None
        if type(policy.action_dist) is not DiagGaussianDistribution or type(policy.mlp_extractor) is not MlpExtractor:
            return None
        obs_space, act_space = policy.observation_space, policy.action_space
        if not (
            type(obs_space) is spaces.Box
            and len(obs_space.shape) == 1
            and type(act_space) is spaces.Box
            and len(act_space.shape) == 1
        ):
            return None
        if type(policy.action_net) is not nn.Linear:
            return None
        # the policy MLP then the mean head (no activation) as one layer table
        table = _layer_table(nn.Sequential(*policy.mlp_extractor.policy_net, policy.action_net))
        fe = policy.pi_features_extractor
        K, partner_table = 0, (np.zeros(0, np.float32), np.zeros((0, 4), np.int64))
        if (type(fe).__module__, type(fe).__name__) == ("training.extractor", "PartnerSetExtractor"):
            K = getattr(fe, "max_partners", None)
            partner_table = _layer_table(getattr(fe, "partner", None))
            if (
                not isinstance(K, int)
                or K < 1
                or partner_table is None
                or len(partner_table[1]) == 0
                or obs_space.shape[0] != obs_dim(1, K)
                or partner_table[1][0, 0] != PARTNER_DIM
            ):
                return None
        elif type(fe) is not FlattenExtractor:
            return None
        if table is None:
            return None
        low = np.ascontiguousarray(act_space.low, np.float32)
        high = np.ascontiguousarray(act_space.high, np.float32)
        return cls(K, partner_table, table, low, high, obs_space.shape[0])

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """``(M, obs_dim)`` observations -> ``(M, act_dim)`` float32 clipped mean actions."""
        x = np.ascontiguousarray(obs, dtype=np.float32)  # SB3's preprocessing of a Box observation
        if x.ndim != 2 or x.shape[1] != self.obs_dim:
            raise ValueError(f"observations of shape {x.shape} for an actor that expects (M, {self.obs_dim})")
        if self.partners:
            x = _partner_set(x, self.partners, *self.partner_table)
        return _clipped(_dense_chain(x, *self.table), self.low, self.high)


class LearnedPolicy(Policy):
    """What every trained network flown as a team policy shares (:class:`PPOPolicy`,
    ``learned_rllib.RLlibPolicy``): the decision interval from the training config, the
    observation layout checked against the network's input before any episode, and
    :meth:`decide`, which pads the env's own layout when the network reads the padded one and
    holds each decision for the interval. A subclass loads its network, calls
    :meth:`_set_layout` and implements :meth:`forward`.
    """

    uses_observations = True
    #: how error messages name the network
    network = "model"

    def _set_layout(self, scenario, trained_action_repeat: int, decision_interval, max_partners, expected) -> None:
        """Set the interval (default: the trained one over the scenario's ``action_repeat``) and
        the partner slots; ``ValueError`` if the team or the network's input ``expected`` does
        not fit them."""
        if decision_interval is None:
            decision_interval = max(1, int(trained_action_repeat) // scenario.action_repeat)
        self.interval = int(decision_interval)
        #: partner slots of the network's padded observation (None: the unpadded layout of one N)
        self.max_partners = max_partners
        N = scenario.n_uavs
        if max_partners is not None and N - 1 > max_partners:
            raise ValueError(
                f"{self.network} has max_partners={max_partners} partner slots: it flies teams of up to "
                f"{max_partners + 1} UAVs, but scenario {scenario.name!r} has {N} UAVs"
            )
        if expected is not None and tuple(expected) != (obs_dim(N, max_partners),):
            raise ValueError(
                f"{self.network} expects observations of shape {tuple(expected)}, but scenario "
                f"{scenario.name!r} with {N} UAVs gives ({obs_dim(N, max_partners)},)"
            )
        self._last = None
        self._calls = 0

    def reset(self, seed: int | None = None) -> None:
        """Forget the held action."""
        super().reset(seed)
        self._last, self._calls = None, 0

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """``(M, obs_dim)`` observations in the network's layout -> ``(M, 2)`` actions."""
        raise NotImplementedError

    def decide(self, team: TeamPicture, obs: np.ndarray | None) -> np.ndarray:
        """Re-decide every ``decision_interval`` calls, hold the action in between."""
        if obs is None:
            raise ValueError(f"{type(self).__name__} needs the observations (policy.uses_observations is True)")
        if self._last is None or self._last.shape[0] != obs.shape[0] or self._calls % self.interval == 0:
            if self.max_partners is not None and obs.shape[-1] == obs_dim(obs.shape[-2]):
                obs = pad_observations(obs, self.max_partners)  # the env's own layout: pad it here
            B, N, d = obs.shape
            self._last = np.asarray(self.forward(obs.reshape(B * N, d)), dtype=np.float64).reshape(B, N, 2)
        else:
            self.held = True
        self._calls += 1
        return self._last


class PPOPolicy(LearnedPolicy):
    """A Stable-Baselines3 PPO model as a team policy (decentralised: one call per UAV).

    Args:
        path: the model zip. ``sb3_model``: an in-memory model instead (evaluation callbacks).
        decision_interval: simulation steps per decision; default from the saved config,
            divided by the scenario's own ``action_repeat``.
        deterministic: use the mean action (default) or sample.
        fast: compute the mean action with :class:`FastActor` (default) when the model's
            architecture allows; ``False`` always calls SB3's ``predict``.

    A model trained on the padded observation (``max_partners = K`` in its config) flies any
    team of ``N <= K + 1`` UAVs: it takes the padded layout as given or pads the unpadded one
    (``observations.pad_observations``), so the env needs no ``max_partners`` of its own.
    """

    name = "ppo"

    def __init__(
        self,
        scenario,
        model,
        path: str | None = None,
        sb3_model=None,
        decision_interval: int | None = None,
        deterministic: bool = True,
        fast: bool = True,
    ):
        super().__init__(scenario, model)
        if not isinstance(fast, bool):
            raise ValueError(f"fast={fast!r} must be True or False")
        if not isinstance(deterministic, bool):
            raise ValueError(f"deterministic={deterministic!r} must be true or false")
        if decision_interval is not None and (
            isinstance(decision_interval, bool) or not isinstance(decision_interval, int) or decision_interval < 1
        ):
            raise ValueError(f"decision_interval={decision_interval!r} must be an integer >= 1 (simulation steps)")
        if sb3_model is None:
            if path is None:
                raise ValueError("PPOPolicy needs a model path (ppo:<model.zip>) or sb3_model")
            sb3_model = load_ppo(path)
        self.sb3 = sb3_model
        self.deterministic = deterministic
        saved = model_config(path) if path else {}
        if path and not saved and decision_interval is None:
            warnings.warn(
                f"model {path} has no training config beside it ({Path(path).with_suffix('.json').name} or "
                "config.json): assuming it decides every simulation step (action_repeat 1); if it was "
                f"trained otherwise, give ppo:{path}[decision_interval=N]",
                UserWarning,
                stacklevel=2,
            )
        # partner slots from the config, else the extractor, else the scenario's own layout
        max_partners = (
            saved.get("max_partners")
            or getattr(self.sb3.policy.features_extractor, "max_partners", None)
            or getattr(scenario, "max_partners", None)
        )
        self._set_layout(
            scenario, saved.get("action_repeat", 1), decision_interval, max_partners, self.sb3.observation_space.shape
        )
        #: the numba forward of the mean action (None: SB3's predict decides every time)
        self.fast_actor = FastActor.from_sb3(self.sb3.policy) if fast else None

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """The mean action through :class:`FastActor` where it applies, else SB3's ``predict``."""
        if (obs.shape[-1],) != self.sb3.observation_space.shape:
            raise ValueError(
                f"observations of shape {obs.shape} for a model that expects {self.sb3.observation_space.shape} per UAV"
            )
        if self.deterministic and self.fast_actor is not None:
            return self.fast_actor(obs)
        return self.sb3.predict(obs, deterministic=self.deterministic)[0]
