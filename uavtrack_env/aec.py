"""The PettingZoo AEC face: the ParallelEnv through PettingZoo's converter, with each action
checked on its own agent's turn.

PettingZoo's ``parallel_to_aec_wrapper`` buffers every agent's action and hands the whole dict
to the parallel env after the last agent: a bad action from ``uav_0`` would then be refused
on the last agent's turn, and stay in the buffer, so every later turn would fail with an error
about ``uav_0``. Here the action is checked when its agent steps, nothing bad is buffered, and
the error names the agent whose turn it is.
"""

from __future__ import annotations

from pettingzoo.utils.conversions import parallel_to_aec_wrapper

from .actions import check_action


class CheckedParallelToAEC(parallel_to_aec_wrapper):
    """``parallel_to_aec_wrapper`` that validates each live agent's action before buffering it."""

    def step(self, action) -> None:
        """Buffer the current agent's action (checked here; ``ValueError`` leaves the turn unchanged)."""
        agent = self.agent_selection
        if not (self.terminations[agent] or self.truncations[agent]):
            action = check_action(agent, action)
        super().step(action)
