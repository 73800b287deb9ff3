"""The action space shared by every face of the env, and its input checks.

An action is ``[turn, speed]`` in [-1, 1]^2 per UAV: ``turn`` is the turn rate as a
fraction of ``omega_max`` (positive = counter-clockwise), ``speed`` maps -1 -> v_min and
+1 -> v_max. Finite values outside [-1, 1] are clipped; NaN, inf, wrong shapes and anything
that is not a real number (strings, complex, objects) raise.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

ACTION_DIM = 2


def action_space() -> spaces.Box:
    """``Box(-1, 1, (2,), float32)``: [turn-rate fraction, speed fraction]."""
    return spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)


def check_action(agent: str, value) -> np.ndarray:
    """One agent's action as a float64 ``(2,)`` array; ``ValueError`` naming agent and value."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError):
        raw = None
    # only real numbers: numpy would turn "0.5" into 0.5 and drop a complex part with a warning
    if raw is None or raw.dtype.kind not in "iuf":
        raise ValueError(f"action for {agent} must be a real numeric array of shape (2,), got {value!r}")
    a = raw.astype(np.float64)
    if a.shape != (ACTION_DIM,):
        raise ValueError(f"action for {agent} must have shape (2,), got shape {a.shape}: {value!r}")
    if not np.isfinite(a).all():
        raise ValueError(f"action for {agent} must be finite, got {value!r}")
    return a


def check_action_batch(actions, num_envs: int, agents: list[str]) -> np.ndarray:
    """A ``(num_envs * N, 2)`` batch as ``(num_envs, N, 2)``; errors name the env and agent."""
    n = len(agents)
    try:
        raw = np.asarray(actions)
    except (TypeError, ValueError):
        raw = None
    if raw is None or raw.dtype.kind not in "iuf":
        raise ValueError(
            f"actions must be a real numeric array of shape ({num_envs * n}, 2), "
            f"got dtype {getattr(raw, 'dtype', type(actions).__name__)}"
        )
    a = raw.astype(np.float64)
    if a.shape != (num_envs * n, ACTION_DIM):
        raise ValueError(f"actions must have shape ({num_envs * n}, 2) = (num_envs * n_uavs, 2), got {a.shape}")
    if np.isfinite(a).all():
        return a.reshape(num_envs, n, ACTION_DIM)
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        slot = int(np.flatnonzero(bad)[0])
        raise ValueError(
            f"action for env {slot // n}, {agents[slot % n]} (slot {slot}) must be finite, got {a[slot].tolist()}"
        )
    return a.reshape(num_envs, n, ACTION_DIM)
