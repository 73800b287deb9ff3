"""Training callbacks: tracking metrics in TensorBoard, held-out evaluation with the
leaderboard's metrics (best model kept), and checkpoints that ``--resume`` picks up."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from baselines import metrics
from baselines.evaluation import EpisodeSpec, run_episodes


class TrackingMetrics(BaseCallback):
    """Logs the training envs' position error and log det of the position information."""

    def __init__(self, venv):
        super().__init__()
        self.venv = venv
        self._err, self._logdet = [], []

    def _on_step(self) -> bool:
        w = self.venv.world
        d = w.estimate_xy - w.target_xy
        self._err.append(float(np.mean(np.hypot(d[:, 0], d[:, 1]))))
        self._logdet.append(float(np.mean(w.info_logdet)))
        return True

    def _on_rollout_end(self) -> None:
        if self._err:
            self.logger.record("tracking/position_error_m", float(np.mean(self._err)))
            self.logger.record("tracking/info_logdet", float(np.mean(self._logdet)))
        self._err, self._logdet = [], []


class EvalAndCheckpoint(BaseCallback):
    """Every ``eval_every`` steps: evaluate on held-out seeds, keep the best; every
    ``checkpoint_every`` steps: save model, reward normaliser and step count."""

    def __init__(self, cfg, out: Path, venv_norm=None):
        super().__init__()
        self.cfg, self.out, self.venv_norm = cfg, out, venv_norm
        self.ckpt_dir = out / "checkpoints"
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        best = out / "best.json"
        self.best = json.loads(best.read_text())["pos_rmse_mean"] if best.exists() else np.inf
        self._next_eval = cfg.eval_every
        self._next_ckpt = cfg.checkpoint_every

    def _init_callback(self) -> None:
        # on resume, continue the schedules from the restored step count
        n = self.model.num_timesteps
        if self.cfg.eval_every:
            self._next_eval = (n // self.cfg.eval_every + 1) * self.cfg.eval_every
        self._next_ckpt = (n // self.cfg.checkpoint_every + 1) * self.cfg.checkpoint_every

    def save_model(self, path: Path) -> Path:
        """Save the model zip with its config JSON beside it (what ``ppo:<zip>`` reads)."""
        self.model.save(path)
        self.cfg.save(path.with_suffix(".json"))
        return path

    def evaluate(self) -> dict:
        """Leaderboard metrics of the current model on ``eval_episodes`` held-out seeds."""
        path = self.save_model(self.out / "eval_current.zip")
        seeds = range(self.cfg.eval_seed, self.cfg.eval_seed + self.cfg.eval_episodes)
        spec = EpisodeSpec(f"ppo:{path}", self.cfg.eval_scenario, overrides=dict(self.cfg.overrides))
        res = run_episodes(spec, seeds, record_tracks=False)
        return metrics.summarise(res["series"], res["dt"], res["n_state"])

    def _on_step(self) -> bool:
        n = self.model.num_timesteps
        if self.cfg.eval_every and n >= self._next_eval:
            self._next_eval += self.cfg.eval_every
            s = self.evaluate()
            for k in ("pos_rmse_mean", "vel_rmse_mean", "entropy_mean", "efficiency", "return_mean",
                      "final_formation_err_deg"):
                self.logger.record(f"eval/{k}", s[k])
            if s["pos_rmse_mean"] < self.best:
                self.best = s["pos_rmse_mean"]
                shutil.copy(self.out / "eval_current.zip", self.out / "best_model.zip")
                self.cfg.save(self.out / "best_model.json")
                (self.out / "best.json").write_text(json.dumps({**s, "timesteps": n}, indent=1))
            if self.verbose:
                print(f"[eval @ {n}] pos RMSE {s['pos_rmse_mean']:.2f} m (best {self.best:.2f})")
        if n >= self._next_ckpt:
            self._next_ckpt += self.cfg.checkpoint_every
            self.checkpoint()
        return True

    def checkpoint(self) -> Path:
        """Save ``checkpoints/ppo_<steps>_steps.zip`` (+ the reward normaliser)."""
        n = self.model.num_timesteps
        path = self.save_model(self.ckpt_dir / f"ppo_{n}_steps.zip")
        if self.venv_norm is not None:
            self.venv_norm.save(str(self.ckpt_dir / f"vecnormalize_{n}_steps.pkl"))
        return path


def latest_checkpoint(out: Path) -> tuple[Path, Path | None] | None:
    """The newest checkpoint zip in ``out/checkpoints`` and its normaliser, if any."""
    zips = sorted((out / "checkpoints").glob("ppo_*_steps.zip"), key=lambda p: int(p.stem.split("_")[1]))
    if not zips:
        return None
    z = zips[-1]
    norm = z.parent / f"vecnormalize_{z.stem.split('_')[1]}_steps.pkl"
    return z, (norm if norm.exists() else None)
