"""The trainer's side of a BenchMARL run flown as a team policy: what ``training.benchmarl_train``
writes into the card for it. The policy itself is ``baselines.learned_benchmarl.BenchMARLPolicy``
(the ``benchmarl:<run>`` spec), below training like the other learned policies; its names are
re-exported here, where ``module:Class`` specs written before it moved name them.
"""

from __future__ import annotations

from baselines.learned_benchmarl import CARD, POLICY, BenchMARLPolicy, load_card, run_folder, used_seeds
from uavtrack_env.observations import obs_dim


def card_fields(experiment) -> dict:
    """What a :class:`BenchMARLPolicy` needs from the run, for its card."""
    env = experiment.test_env
    sc = env.base_env.scenario if hasattr(env, "base_env") else env.scenario
    return {"action_repeat": int(sc.action_repeat), "obs_dim": obs_dim(sc.n_uavs, sc.max_partners)}


__all__ = ["BenchMARLPolicy", "run_folder", "load_card", "used_seeds", "card_fields", "CARD", "POLICY"]
