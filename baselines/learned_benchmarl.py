"""A policy trained by ``training.benchmarl_train`` as a team policy: ``benchmarl:<run>`` (needs the
``[benchmarl]`` extra, in its own venv ``.venv/benchmarl``).

    python -m baselines.leaderboard --task approach-3 --policies feedback benchmarl:runs/mappo

``<run>`` is the run's experiment folder, its ``uavtrack_card.json``, a checkpoint inside it, or
the trainer's ``--out`` folder where that holds one run.
The trainer saves the collection policy (BenchMARL's actor with its action head) as ``policy.pt``
beside the card; it decides for all ``B * N`` UAVs of a batch in one forward pass, with the
deterministic action (the mode of its distribution) unless ``deterministic=False``.
``policy.pt`` is a pickled torch module, loaded with ``weights_only=False``: trusted files
only, as a BenchMARL checkpoint itself is.

The card's seeds (``used_seeds``) are those the run trained on: the leaderboard refuses to score
the run on any of them before any work (``baselines.tasks.check_seeds``, as for ``ppo:`` models),
and :meth:`BenchMARLPolicy.reset` refuses an episode batch whose first seed lies among them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .learned import LearnedPolicy

#: what running a ``benchmarl:`` spec needs, and where it comes from
NEEDS = (
    "BenchMARL and TorchRL: pip install -e '.[benchmarl]' in a venv of its own (.venv/benchmarl, see make test-marl)"
)


#: the trainer's files in the experiment folder
CARD, POLICY = "uavtrack_card.json", "policy.pt"


def run_folder(path: str | Path) -> Path:
    """The experiment folder of ``path``: the folder, its card, a checkpoint inside it, or the
    trainer's ``--out`` folder where that holds exactly one run."""
    p = Path(path)
    for cand in (p, p.parent, p.parent.parent):
        if (cand / CARD).is_file():
            return cand
    runs = sorted(c for c in p.iterdir() if (c / CARD).is_file()) if p.is_dir() else []
    if len(runs) == 1:
        return runs[0]
    if runs:  # BenchMARL names each run folder itself: which one is meant cannot be guessed
        names = ", ".join(r.name for r in runs)
        raise ValueError(f"{str(path)!r} holds {len(runs)} BenchMARL runs ({names}): name one of them")
    raise ValueError(f"no BenchMARL run of training.benchmarl_train at {str(path)!r} (no {CARD} there or above)")


def load_card(path: str | Path) -> dict:
    """The run's card (``training.benchmarl_train``)."""
    return json.loads((run_folder(path) / CARD).read_text())


def used_seeds(path: str | Path) -> list[range]:
    """The seed ranges the run's envs started from (its card's ``used_seeds``)."""
    return [range(int(lo), int(hi) + 1) for lo, hi in load_card(path)["used_seeds"]]


class BenchMARLPolicy(LearnedPolicy):
    """A BenchMARL collection policy (``policy.pt`` of a run) flying every UAV of a batch.

    Args:
        path: the run (see the module docstring).
        decision_interval: simulation steps per decision; default: the run's ``action_repeat``
            over the scenario's own.
        deterministic: the mode of the action distribution (default) or a sample.
    """

    network = "BenchMARL policy"

    def __init__(self, scenario, model, path: str | Path, decision_interval: int | None = None, deterministic=True):
        super().__init__(scenario, model)
        if not isinstance(deterministic, bool):
            raise ValueError(f"deterministic must be True or False, got {deterministic!r}")
        folder = run_folder(path)
        card = load_card(folder)
        if card["n_uavs"] != scenario.n_uavs:
            raise ValueError(
                f"{self.network} at {str(path)!r} flies teams of {card['n_uavs']} UAVs, "
                f"but scenario {scenario.name!r} has {scenario.n_uavs}"
            )
        self._set_layout(scenario, card["action_repeat"], decision_interval, None, (card["obs_dim"],))
        import torch

        self._torch = torch
        # the trainer's own pickle of BenchMARL's module (see the module docstring)
        self._policy = torch.load(folder / POLICY, map_location="cpu", weights_only=False)
        self.deterministic = deterministic
        self._used = used_seeds(folder)
        self.path = folder

    def reset(self, seed: int | None = None) -> None:
        """Forget the held action; refuse a seed the run trained on."""
        if seed is not None and any(seed in r for r in self._used):
            r = next(r for r in self._used if seed in r)
            raise ValueError(
                f"{self.network} at {str(self.path)!r} trained on seeds {r.start}…{r.stop - 1}; "
                f"refusing to score it on seed {seed} — use held-out seeds"
            )
        super().reset(seed)

    def forward(self, obs: np.ndarray) -> np.ndarray:
        """``(B * N, obs_dim)`` observations -> ``(B * N, 2)`` actions, in one forward pass."""
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        from uavtrack_env.torchrl_face import GROUP

        torch, N = self._torch, self.n_uavs
        x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32)).reshape(-1, N, obs.shape[-1])
        mode = ExplorationType.DETERMINISTIC if self.deterministic else ExplorationType.RANDOM
        with torch.no_grad(), set_exploration_type(mode):
            td = self._policy(TensorDict({GROUP: {"observation": x}}, batch_size=(x.shape[0],)))
        return td.get((GROUP, "action")).reshape(-1, 2).numpy().astype(np.float64)


def check_run(path: str | Path) -> None:
    """``ValueError`` before any work if ``path`` is no run of ``training.benchmarl_train`` or the
    libraries its ``policy.pt`` needs are missing."""
    folder = run_folder(path)
    if not (folder / POLICY).is_file():
        raise ValueError(f"BenchMARL run {str(folder)!r} has no {POLICY} (the trainer writes it when the run ends)")
    try:
        import benchmarl  # noqa: F401
        import tensordict  # noqa: F401
        import torchrl  # noqa: F401
    except ImportError as e:
        raise ValueError(f"benchmarl: policies need {NEEDS} ({e.name} is missing here)") from None


__all__ = ["BenchMARLPolicy", "run_folder", "load_card", "used_seeds", "check_run", "CARD", "POLICY"]
