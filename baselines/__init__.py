"""Policies for uavtrack: the paper's guidance laws, references and learned models.

    policy = baselines.make_policy("feedback", env, k=(1.5, 1.5))

Registry names: ``feedback``, ``rho``, ``lgvf``, ``pursuit``, ``offset_pursuit``, ``random``; ``ppo:<model.zip>``
loads a Stable-Baselines3 model; ``rllib:<checkpoint>`` an RLlib checkpoint of
``training.train_rllib`` (``pip install .[rllib]``); ``benchmarl:<run>`` a run of
``training.benchmarl_train`` (``[benchmarl]``); ``module:Class`` loads any user Policy subclass. The
``<kind>:`` prefixes are registered in one table, ``baselines.specs.SPEC_KINDS``.

``module:Class`` imports and runs that module: it is trusted code, like a model zip's
``vecnormalize*.pkl`` (``ppo:<zip>`` itself loads without unpickling; see ``baselines.learned``).
"""

from __future__ import annotations

import importlib
import traceback
from pathlib import Path
from typing import TYPE_CHECKING

import uavtrack_env
from uavtrack_env import plugins
from uavtrack_env.numba_cache import refresh as _refresh_numba_cache

# the guidance kernels inline uavtrack_env's compiled helpers: a change there also drops these
_refresh_numba_cache(Path(__file__).resolve().parent, Path(uavtrack_env.__file__).resolve().parent)

if TYPE_CHECKING:
    from .policy import Policy


def __getattr__(name: str):
    # Policy (and the compiled helpers it imports) loads on first use, so that importing a
    # command line of this package (its --help) loads no numba kernel
    if name == "Policy":
        from .policy import Policy

        return Policy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# name -> (module, class), imported on first use so that e.g. torch loads only for RHO/PPO
REGISTRY = {
    "feedback": ("baselines.feedback", "FeedbackGuidance"),
    "rho": ("baselines.rho", "RecedingHorizon"),
    "lgvf": ("baselines.lgvf", "LGVF"),
    "pursuit": ("baselines.simple", "Pursuit"),
    "offset_pursuit": ("baselines.simple", "OffsetPursuit"),
    "random": ("baselines.simple", "RandomPolicy"),
}


def names() -> list[str]:
    """The registered scripted policies."""
    return list(REGISTRY)


def policy_class(name: str) -> type:
    """Resolve a registry name, ``<kind>:<path>`` (after its kind's check) or ``module:Class`` to a Policy class."""
    from .specs import kinds_text, spec_kind

    learned = spec_kind(name)
    if learned is not None:
        kind, path = learned
        if kind.check is not None:
            kind.resolve(kind.check)(path)  # fails before any work: nothing at path, or its library missing
        return kind.resolve(kind.policy)
    if name in REGISTRY:
        mod, cls = REGISTRY[name]
    elif ":" in name:
        mod, cls = name.split(":", 1)
    else:
        raise ValueError(
            f"unknown policy {name!r}; registered: {', '.join(names())}, or {kinds_text()}, or module:Class"
        )
    plugins.guard_cache(mod)  # a user's numba cache compiled from other sources goes first
    try:
        obj = getattr(importlib.import_module(mod), cls)
    except ImportError as e:
        # the module itself missing is a one-liner; a failure inside it keeps its traceback
        missing = e.name is not None and (mod == e.name or mod.startswith(e.name + "."))
        why = str(e) if missing else "".join(traceback.format_exception(e)).rstrip()
        raise ValueError(f"policy {name!r}: cannot import module {mod!r} ({why})") from None
    except AttributeError:
        raise ValueError(f"policy {name!r}: module {mod!r} has no attribute {cls!r}") from None
    from .policy import Policy

    if not (isinstance(obj, type) and issubclass(obj, Policy)):
        raise ValueError(f"policy {name!r} is {obj!r}, not a subclass of baselines.Policy")
    return obj


def make_policy(name: str, env, **params) -> Policy:
    """Build policy ``name`` for ``env`` (a ParallelEnv or VecEnv) with its parameters.

    ``keepout_shield=RADIUS`` [m], accepted by every policy, puts :mod:`baselines.shield` after
    it: no UAV inside that radius of the estimate keeps closing (e.g.
    ``feedback[keepout_shield=18500]``; a ``ppo:`` model whose config names a radius flies behind
    it unless given ``keepout_shield=0``). On a networked scenario (``Scenario.networked``) the
    policy is a :class:`~baselines.decentralised.DecentralisedPolicy`: one copy per UAV, each
    flying its UAV from its own picture; a policy that reads only each agent's observation
    (``reads_team`` False, no shield: the learned ones) is already decentralised and is returned
    as it is.
    """
    from .shield import check_radius
    from .specs import spec_kind

    shield = params.pop("keepout_shield", None)
    learned = spec_kind(name)

    def build() -> Policy:
        if learned is not None:  # <kind>:<path>: the class gets the path as its own parameter
            policy = policy_class(name).from_env(env, path=learned[1], **params)
        else:
            policy = policy_class(name).from_env(env, **params)
        if shield is not None:  # else the class's own default (a model's config may name one)
            policy.keepout_shield = check_radius(shield)
        return policy

    if not env.scenario.networked:
        return build()
    first = build()
    if not first.reads_team and not first.keepout_shield:
        return first  # each agent's row from its own observation: decentralised as it stands
    # on a network each UAV flies its own copy from its own picture (baselines/decentralised.py)
    from .decentralised import DecentralisedPolicy

    world = env.world if hasattr(env, "world") else env
    return DecentralisedPolicy([first] + [build() for _ in range(env.scenario.n_uavs - 1)], world)


__all__ = ["Policy", "make_policy", "names", "policy_class", "REGISTRY"]
