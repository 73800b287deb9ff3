"""Reference policies at the bottom of the leaderboard (docs/model.md §3.4): pursuit and random."""

from __future__ import annotations

import numpy as np

from uavtrack_env.team import TeamPicture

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


class RandomPolicy(Policy):
    """Uniform actions in [-1, 1]² per UAV (docs/model.md §3.4), drawn from the generator ``reset(seed)`` seeds."""

    name = "random"

    def decide(self, team: TeamPicture, obs) -> np.ndarray:
        """``(B, N, 2)`` i.i.d. uniform actions (turn-rate and speed fractions)."""
        B, N = team.uav_states.shape[:2]
        return self.rng.uniform(-1.0, 1.0, size=(B, N, 2))


__all__ = ["Pursuit", "RandomPolicy"]
