"""Decentralised flying on a network: each UAV runs its own copy of a policy on its own picture.

On a network (``Scenario.networked``, docs/model.md §8) no UAV holds the fused picture. Each UAV
``i`` runs a copy of the policy, as a real team would load the same law onto every aircraft:
copy ``i`` decides for the whole team from UAV ``i``'s picture (``World.team(uav=i)``: its own
filter, the partner states it last received) and only UAV ``i``'s row of that decision is
flown. Every copy keeps its own plan and state, reset with the same seed. On a perfect network
every picture is the fused one, so every copy decides what the one policy would, and the
trajectories are today's bit for bit (tests/test_network.py). ``baselines.make_policy`` wraps
every policy this way on a networked scenario.
"""

from __future__ import annotations

import numpy as np

from uavtrack_env.team import TeamPicture

from .policy import Policy, picture_of


class DecentralisedPolicy(Policy):
    """N copies of one policy, copy ``i`` flying UAV ``i`` from UAV ``i``'s own picture.

    Args:
        copies: one policy per UAV (the same spec, built N times).
        world: the World the policy flies in: its per-UAV pictures (``World.pictures``) are what
            the copies read; the ``team`` that :meth:`act_batch` gets (the fused reference picture)
            is not read.
    """

    def __init__(self, copies: list[Policy], world):
        first = copies[0]
        super().__init__(first.scenario, first.motion_model)
        if len(copies) != self.n_uavs:
            raise ValueError(f"a decentralised policy needs one copy per UAV ({self.n_uavs}), got {len(copies)}")
        #: the per-UAV copies (copy i flies UAV i)
        self.copies = list(copies)
        self.world = world
        self.name = first.name
        self.uses_observations = first.uses_observations
        self._pictures: tuple[TeamPicture, ...] | None = None

    def reset(self, seed: int | None = None) -> None:
        """Reset every copy with ``seed`` (so each starts as the one policy would)."""
        super().reset(seed)
        for c in self.copies:
            c.reset(seed)

    def decide(self, team: TeamPicture, obs: np.ndarray | None) -> np.ndarray:
        """UAV ``i``'s row of copy ``i``'s decision on UAV ``i``'s picture, for every ``i``."""
        pictures = self._pictures if self._pictures is not None else self.world.pictures()
        B = pictures[0].uav_states.shape[0]
        out = np.empty((B, self.n_uavs, 2))
        held = True
        for i, (policy, picture) in enumerate(zip(self.copies, pictures)):
            out[:, i] = policy.act_batch(picture, obs)[:, i]
            held = held and policy.held
        self.held = held
        return out

    def act(self, observations: dict, infos: dict) -> dict:
        """PettingZoo adapter (B = 1): each agent's copy reads that agent's own ``infos[agent]["team"]``."""
        self._pictures = tuple(picture_of(infos[a]) for a in observations)
        try:
            return super().act(observations, infos)
        finally:
            self._pictures = None
