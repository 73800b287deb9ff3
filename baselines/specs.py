"""Policy specs: how a command line names a policy, and the one table of spec kinds.

A spec is a registry name (``feedback``), ``module:Class`` or ``<kind>:<path>`` for a learned
policy, each optionally with parameters written ``name[key=value,...]`` (JSON values)::

    feedback[k=[2.0,2.0],handover=false]
    ppo:baselines/models/ppo_paper-2uav.zip
    rllib:runs/rllib/checkpoint
    benchmarl:runs/benchmarl/<run>
    mypkg.policies:MyPolicy[gain=2]

:data:`SPEC_KINDS` is the one place a ``<kind>:`` prefix is registered: the policy class it
builds (imported only when a spec of that kind is built, so torch, RLlib or BenchMARL load only
for their own specs), the check that its path can load before any work, and where its card
records the seeds it trained on (``baselines.tasks.check_seeds`` refuses those). Nothing here
imports numba, torch or the environment at module level.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass
from pathlib import Path

MODELS_DIR = Path(__file__).parent / "models"
#: The policy label the leaderboard's paired differences are taken against unless told otherwise.
DEFAULT_REFERENCE = "feedback"


@dataclass(frozen=True)
class SpecKind:
    """One ``<kind>:<path>`` spec kind.

    Attributes:
        prefix: the kind as written before the colon (``ppo``).
        policy: ``module:Class`` of the Policy class; built as ``Class.from_env(env, path=<path>, **params)``.
        what: what the path names, for help and error texts.
        check: ``module:function`` raising ``ValueError`` if the path cannot load (``None``: the
            class's own constructor says so).
        used_seeds: ``module:function`` giving the seed ranges the path's card says it used, or
            ``None`` where it has no card (``None``: the kind records none).
        extra: the ``pip install`` extra that provides the kind's libraries (for messages).
    """

    prefix: str
    policy: str
    what: str
    check: str | None = None
    used_seeds: str | None = None
    extra: str = "train"

    def resolve(self, target: str):
        """Import ``module:name`` (one of this kind's fields)."""
        mod, name = target.split(":")
        return getattr(importlib.import_module(mod), name)


SPEC_KINDS: dict[str, SpecKind] = {
    k.prefix: k
    for k in (
        SpecKind("ppo", "baselines.learned:PPOPolicy", "<model.zip>", used_seeds="baselines.model_zip:used_seeds"),
        SpecKind(
            "rllib",
            "baselines.learned_rllib:RLlibPolicy",
            "<checkpoint>",
            check="baselines.learned_rllib:check_checkpoint",
            extra="rllib",
        ),
        SpecKind(
            "benchmarl",
            "baselines.learned_benchmarl:BenchMARLPolicy",
            "<run folder or checkpoint>",
            check="baselines.learned_benchmarl:check_run",
            used_seeds="baselines.learned_benchmarl:used_seeds",
            extra="benchmarl",
        ),
    )
}


def spec_kind(name: str) -> tuple[SpecKind, str] | None:
    """``(kind, path)`` for a ``<kind>:<path>`` policy name, ``None`` for a registry name or ``module:Class``."""
    prefix, colon, path = name.partition(":")
    if colon and prefix in SPEC_KINDS:
        return SPEC_KINDS[prefix], path
    return None


def kinds_text() -> str:
    """The spec kinds for help texts: ``ppo:<model.zip>, rllib:<checkpoint>, ...``."""
    return ", ".join(f"{k.prefix}:{k.what}" for k in SPEC_KINDS.values())


def shipped_models(scenario: str | None = None) -> list[str]:
    """``ppo:<zip>`` specs of the models shipped in ``baselines/models`` (for ``scenario`` if given)."""
    zips = sorted(MODELS_DIR.glob("*.zip")) if MODELS_DIR.exists() else []
    return [f"ppo:{_short_path(z)}" for z in zips if scenario is None or scenario in z.stem]


def _short_path(path: Path) -> str:
    # relative to the working directory when under it: no home paths in the records
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def policy_label(spec: str) -> str:
    """Short display name (``ppo:path/to/x.zip`` -> ``ppo:x``; parameters kept as written)."""
    name, _ = split_params(spec)
    short = name
    if spec_kind(name) is not None:
        kind, path = name.split(":", 1)
        short = f"{kind}:{Path(path).stem}"
    return short + spec[len(name) :]


def _split_top(text: str) -> list[str]:
    # split on commas outside brackets, braces and quotes, so JSON lists stay whole
    parts, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append("".join(cur))
            cur = []
            continue
        cur.append(ch)
    parts.append("".join(cur))
    return [p.strip() for p in parts if p.strip()]


def split_params(spec: str) -> tuple[str, dict]:
    """``name[key=value,...]`` -> ``(name, {key: value})``; values parse as JSON where they do.

    ``feedback[k=[2.0,2.0],handover=false]`` -> ``("feedback", {"k": [2.0, 2.0], "handover": False})``.
    The square brackets keep parameters apart from ``module:Class`` and ``ppo:<path>``.
    """
    if not spec.endswith("]") or "[" not in spec:
        if "[" in spec or "]" in spec:
            raise ValueError(f"policy {spec!r}: parameters are written name[key=value,...]")
        return spec, {}
    name, inner = spec[: spec.index("[")], spec[spec.index("[") + 1 : -1]
    if not name:
        raise ValueError(f"policy {spec!r}: a policy name must come before [parameters]")
    params = {}
    for item in _split_top(inner):
        key, eq, val = item.partition("=")
        key = key.strip()
        if not eq or not key.isidentifier():
            raise ValueError(f"policy {spec!r}: parameter {item!r} is not key=value")
        try:
            params[key] = json.loads(val)
        except json.JSONDecodeError:
            params[key] = val.strip()
    return name, params


def unique_labels(specs: list[str]) -> dict[str, str]:
    """A distinct display label per spec: models with the same file name get their folders."""
    labels = {s: policy_label(s) for s in specs}
    for depth in range(2, 6):
        dup = {lab for lab in labels.values() if list(labels.values()).count(lab) > 1}
        if not dup:
            break
        for s in specs:
            name, _ = split_params(s)
            if labels[s] in dup and spec_kind(name) is not None:
                kind, path = name.split(":", 1)
                p = Path(path)
                tail = "/".join((p.parent.parts[-(depth - 1) :] if depth > 1 else ()) + (p.stem,))
                labels[s] = f"{kind}:{tail}" + s[len(name) :]
    seen: dict[str, int] = {}
    for s in specs:  # still equal (same folders): number them, keep both rows
        seen[labels[s]] = seen.get(labels[s], 0) + 1
        if seen[labels[s]] > 1:
            labels[s] = f"{labels[s]}#{seen[labels[s]]}"
    return labels


_LOADED: dict = {}  # ppo spec -> its SB3 model, loaded once per run for the checks


def forget_loaded() -> None:
    """Drop the models :func:`check_policy` kept (a model file may have changed since an earlier run)."""
    _LOADED.clear()


def check_policy(spec: str, scenario) -> None:
    """Build ``spec`` for ``scenario`` (as the workers will); raises ``ValueError`` saying why not."""
    from uavtrack_env.world import World

    from . import make_policy
    from .policy import Policy

    name, params = split_params(spec)
    if name in _LOADED:  # the same zip for another scenario: reuse the network, check the layout
        params = {**params, "sb3_model": _LOADED[name]}
    try:
        pol = make_policy(name, World(scenario, num_envs=1), **params)
        if name.startswith("ppo:"):
            _LOADED[name] = getattr(pol, "copies", [pol])[0].sb3  # a shielded one flies a copy per UAV on a network
    except (ValueError, TypeError, ImportError, AttributeError, FileNotFoundError) as e:
        raise ValueError(f"policy {spec!r} cannot run scenario {scenario.name!r}: {e}") from e
    if not isinstance(pol, Policy):
        raise ValueError(f"policy {spec!r} is a {type(pol).__name__}, not a baselines.Policy subclass")
    if type(pol).decide is Policy.decide:
        raise ValueError(f"policy {spec!r} ({type(pol).__name__}) does not implement decide(team, obs)")
