"""Reference policies (docs/model.md §3.4): pursuit, offset pursuit and random."""

from __future__ import annotations

import numpy as np

from uavtrack_env.team import TeamPicture

from .lgvf import HandOver
from .policy import Policy


class Pursuit(Policy):
    """Fly straight at the estimated target at cruise speed (docs/model.md §3.4).

    ``ψ_i = atan2(ŷ_t - y_i, x̂_t - x_i)``, ``v_i = v_cruise``: every UAV keeps its initial
    bearing, so the team never triangulates; the floor a cooperative law must beat.
    """

    name = "pursuit"

    def guidance(self, team: TeamPicture) -> tuple[np.ndarray, np.ndarray]:
        """Heading ``(B, N)`` [rad] at the estimate and cruise speed ``(B, N)`` [m/s]."""
        d = self.estimate_xy(team)[:, None, :] - team.uav_states[..., :2]
        heading = np.arctan2(d[..., 1], d[..., 0])
        return heading, np.full(heading.shape, self.scenario.v_cruise)

    def decide(self, team: TeamPicture, obs) -> np.ndarray:
        """``(B, N, 2)`` actions from :meth:`guidance` through the turn-rate limit (docs/model.md §1.1)."""
        return self.command(team, *self.guidance(team))


class OffsetPursuit(Policy):
    """Pursuit with fixed heading offsets that fan the team out, then the LGVF orbit (docs/model.md §3.4).

    The heuristic a new user writes first: UAV ``i`` flies at the estimate turned by ``β_i``,
    ``ψ_i = θ_i + π - β_i`` (``θ_i`` its bearing from the estimate), with the offsets spread
    evenly over ``[-offset, +offset]`` in the order of the bearings, so the outer UAVs turn
    outward and the bearings spread at ``v sin β_i / r_i`` while every UAV closes at
    ``v cos β_i``. There is no feedback on the separations: the offsets never change. Inside
    ``standoff`` of the estimate a UAV hands over to the LGVF orbit (``lgvf.HandOver``), as
    feedback guidance does. On the board to show what the paper's laws add over it.

    Args:
        offset_deg: the outermost UAVs' heading offset [deg] **(chosen)** 45, not tuned: half
            a right angle, closing at 0.71 v.
        standoff: the hand-over radius [m] (20 km, feedback guidance's R0).
    """

    name = "offset_pursuit"

    def __init__(self, scenario, model, offset_deg: float = 45.0, standoff: float = 20_000.0):
        super().__init__(scenario, model)
        if isinstance(offset_deg, bool) or not (isinstance(offset_deg, (int, float)) and 0.0 <= offset_deg < 90.0):
            raise ValueError(f"offset_deg must be a number in [0, 90) degrees, got {offset_deg!r}")
        self.offset = float(np.radians(offset_deg))
        self.orbit = HandOver(standoff)

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode: forget the hand-over latch."""
        super().reset(seed)
        self.orbit.reset()

    def decide(self, team: TeamPicture, obs) -> np.ndarray:
        """``(B, N, 2)``: the offset pursuit headings at cruise speed, the orbit once handed over."""
        d = team.uav_states[..., :2] - self.estimate_xy(team)[:, None, :]
        theta = np.arctan2(d[..., 1], d[..., 0])
        N = theta.shape[1]
        # bearings relative to their circular mean, so the order does not wrap at ±π
        mean = np.angle(np.exp(1j * theta).sum(axis=1))
        order = np.argsort(np.argsort(np.angle(np.exp(1j * (theta - mean[:, None]))), axis=1), axis=1)
        beta = self.offset * (2.0 * order / (N - 1) - 1.0) if N > 1 else np.zeros_like(theta)
        self.orbit.update(self, team)
        return self.orbit.apply(self, team, self.command(team, theta + np.pi - beta))


class RandomPolicy(Policy):
    """Uniform actions in [-1, 1]² per UAV (docs/model.md §3.4), drawn from the generator ``reset(seed)`` seeds."""

    name = "random"

    def decide(self, team: TeamPicture, obs) -> np.ndarray:
        """``(B, N, 2)`` i.i.d. uniform actions (turn-rate and speed fractions)."""
        B, N = team.uav_states.shape[:2]
        return self.rng.uniform(-1.0, 1.0, size=(B, N, 2))


__all__ = ["OffsetPursuit", "Pursuit", "RandomPolicy"]
