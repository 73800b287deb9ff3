"""uavtrack_env: cooperative multi-UAV target tracking as PettingZoo and SB3 environments.

    import uavtrack_env
    env = uavtrack_env.parallel_env("paper-3uav")          # PettingZoo ParallelEnv
    aec = uavtrack_env.env("paper-3uav")                   # PettingZoo AEC env
    venv = uavtrack_env.vector_env(64, "paper-3uav")       # SB3 VecEnv, n_envs = 64 envs x 3 UAVs = 192 slots
    venv = uavtrack_env.vector_env(4096, threads=2)        # the same numbers, on 2 cores
    venv = uavtrack_env.mixed_vector_env({"random-2uav": 8, "random-4uav": 8})  # N = 2 and 4, one VecEnv
    tenv = uavtrack_env.torchrl_env(64, "paper-3uav", seed=0)  # TorchRL EnvBase, batch (64,) (the [marl] extra)

All three run the same batched core (``World``); see docs/model.md for the models.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from .numba_cache import refresh as _refresh_numba_cache

# before any compiled function is loaded: a cache compiled from other sources is dropped
_refresh_numba_cache(Path(__file__).resolve().parent)

if TYPE_CHECKING:  # the SB3 and AEC faces import their libraries only when asked for
    from pettingzoo.utils.wrappers import OrderEnforcingWrapper

    from . import fim, scenarios
    from .aec import CheckedParallelToAEC
    from .mixed import MixedVecEnv
    from .parallel import UavTrackParallelEnv
    from .scenarios import Scenario
    from .team import TeamPicture
    from .torchrl_face import UavTrackTorchRLEnv
    from .vector import UavTrackVecEnv
    from .world import World

__version__ = "0.1.0"

#: Names imported on first use (PEP 562), so ``import uavtrack_env`` (every CLI's ``--help``,
#: ``uavtrack_env.plugins``, ``uavtrack_env.settings``) loads no compiled kernel, PettingZoo
#: or SciPy until something needs them: ``{name: submodule}`` for the classes; a submodule's own
#: name (``fim``, ``scenarios``, ``world``, ...) loads that submodule
_LAZY = {"Scenario": "scenarios", "UavTrackParallelEnv": "parallel", "TeamPicture": "team", "World": "world"}


def __getattr__(name: str):
    import importlib
    import importlib.util

    if name in _LAZY:
        value = getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    elif not name.startswith("_") and importlib.util.find_spec(f"{__name__}.{name}") is not None:
        value = importlib.import_module(f"{__name__}.{name}")  # uavtrack_env.world and the like
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


__all__ = [
    "parallel_env",
    "env",
    "raw_env",
    "vector_env",
    "mixed_vector_env",
    "torchrl_env",
    "Scenario",
    "TeamPicture",
    "World",
    "UavTrackParallelEnv",
    "scenarios",
    "fim",
    "__version__",
]


def parallel_env(
    scenario: str | Scenario = "paper-2uav", render_mode: str | None = None, max_cycles: int | None = None, **overrides
) -> UavTrackParallelEnv:
    """The PettingZoo ParallelEnv for ``scenario`` (a preset name or a Scenario).

    ``max_cycles``: decisions per episode, PettingZoo's usual option (sets the horizon).
    """
    from .parallel import UavTrackParallelEnv

    return UavTrackParallelEnv(scenario, render_mode=render_mode, max_cycles=max_cycles, **overrides)


def raw_env(
    scenario: str | Scenario = "paper-2uav", render_mode: str | None = None, max_cycles: int | None = None, **overrides
) -> CheckedParallelToAEC:
    """The AEC env without PettingZoo's order-enforcing wrapper (each action checked on its turn)."""
    from .aec import CheckedParallelToAEC

    return CheckedParallelToAEC(parallel_env(scenario, render_mode=render_mode, max_cycles=max_cycles, **overrides))


def env(
    scenario: str | Scenario = "paper-2uav", render_mode: str | None = None, max_cycles: int | None = None, **overrides
) -> OrderEnforcingWrapper:
    """The PettingZoo AEC env (agents act in turn; the step happens when all have acted)."""
    from pettingzoo.utils.wrappers import OrderEnforcingWrapper

    return OrderEnforcingWrapper(raw_env(scenario, render_mode=render_mode, max_cycles=max_cycles, **overrides))


def vector_env(
    n_envs: int | None = None,
    scenario: str | Scenario = "paper-2uav",
    seed: int | None = None,
    threads: int | None = None,
    render_mode: str | None = None,
    max_cycles: int | None = None,
    *,
    num_envs: int | None = None,
    **overrides,
) -> UavTrackVecEnv:
    """The SB3 VecEnv: ``n_envs`` envs (B, default 1) x N UAVs = ``n_slots`` slots sharing one policy.

    ``num_envs=`` is the older keyword for ``n_envs`` (give one of them). On the returned object
    ``num_envs`` is SB3's count, the slots (B·N); ``n_envs`` and ``n_slots`` name both counts.
    ``threads``: CPU threads a step may use; the numbers are the same for any value. ``None``
    (the default): one per 1024 envs up to numba's thread count (``NUMBA_NUM_THREADS``), so a
    batch below 2048 envs stays on one thread (``world.auto_threads``); training passes 1.
    ``render_mode="rgb_array"``: ``render()`` draws env 0 (for SB3's ``VecVideoRecorder``).
    """
    from .vector import UavTrackVecEnv

    return UavTrackVecEnv(
        n_envs,
        scenario,
        seed=seed,
        threads=threads,
        render_mode=render_mode,
        max_cycles=max_cycles,
        num_envs=num_envs,
        **overrides,
    )


def mixed_vector_env(
    mix: dict[str | Scenario, int],
    seed: int | None = None,
    max_partners: int | None = None,
    threads: int = 1,
    **overrides,
) -> MixedVecEnv:
    """One SB3 VecEnv over several team sizes: ``mix`` is ``{scenario: n_envs}``.

    Every slot gets the padded observation with ``max_partners`` partner slots (default: the
    largest team's ``N - 1``); see ``uavtrack_env.mixed``.
    """
    from .mixed import MixedVecEnv

    return MixedVecEnv(mix, seed=seed, max_partners=max_partners, threads=threads, **overrides)


def torchrl_env(
    n_envs: int | None = None,
    scenario: str | Scenario = "paper-2uav",
    seed: int | None = None,
    threads: int = 1,
    max_cycles: int | None = None,
    *,
    device="cpu",
    infos: bool | str = True,
    **overrides,
) -> UavTrackTorchRLEnv:
    """The TorchRL ``EnvBase``: ``n_envs`` envs as ``batch_size (n_envs,)``, the UAVs in one group ``"uav"``.

    Env ``b`` seeded ``seed`` replays ``parallel_env(...).reset(seed=seed + b)``; the keys (observation,
    reward, done, global ``"state"``, ``"info"``) are listed in ``uavtrack_env.torchrl_face``.
    Needs the ``[marl]`` extra (torchrl), imported only here.
    """
    from .torchrl_face import UavTrackTorchRLEnv

    return UavTrackTorchRLEnv(
        n_envs, scenario, seed=seed, threads=threads, max_cycles=max_cycles, device=device, infos=infos, **overrides
    )
