"""Training callbacks: tracking metrics in TensorBoard, held-out evaluation with the
leaderboard's metrics (best model kept), and checkpoints that ``--resume`` picks up.

Every file is written atomically (temporary file, then rename), so ``kill -9`` mid-save
leaves the previous file, never a truncated one. A checkpoint is taken between rollouts,
after the update: its step count is exactly the experience its weights have learned from,
so a resumed run neither repeats nor drops a rollout.
"""

from __future__ import annotations

import json
import sys
import warnings
import zipfile
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from baselines import tasks
from baselines.atomic import save_with, write_bytes, write_json
from baselines.evaluation import EpisodeSpec, summarise_episodes
from baselines.learned import safe_custom_objects

from .curves import eval_tag


def save_model(model, cfg, path: Path) -> Path:
    """Save an SB3 model zip atomically, with its config JSON beside it (what ``ppo:<zip>`` reads)."""
    path = Path(path)
    cfg.save(path.with_suffix(".json"))
    save_with(path, model.save)
    return path


class TrackingMetrics(BaseCallback):
    """Logs the training envs' position error and log det of the position information."""

    def __init__(self, venv):
        super().__init__()
        self.venv = venv
        self._err, self._logdet = [], []

    def _on_step(self) -> bool:
        worlds = getattr(self.venv, "worlds", None) or [self.venv.world]  # a mixed-N env has several
        d = np.concatenate([w.estimate_xy - w.target_xy for w in worlds])
        self._err.append(float(np.mean(np.hypot(d[:, 0], d[:, 1]))))
        self._logdet.append(float(np.mean(np.concatenate([w.info_logdet for w in worlds]))))
        return True

    def _on_rollout_end(self) -> None:
        if self._err:
            self.logger.record("tracking/position_error_m", float(np.mean(self._err)))
            self.logger.record("tracking/info_logdet", float(np.mean(self._logdet)))
        self._err, self._logdet = [], []


def _selection_key(summary: dict) -> tuple[float, float]:
    """Model selection order: the share of episodes breaking a rule, then the position RMSE
    (a ``best.json`` written before the arrival rule has no violation share: counted as 0)."""
    return (float(summary.get("violation_rate", 0.0)), float(summary["pos_rmse_mean"]))


class EvalAndCheckpoint(BaseCallback):
    """Every ``eval_every`` steps: evaluate on held-out seeds, keep the best; every
    ``checkpoint_every`` steps: save model, reward normaliser and step count."""

    def __init__(self, cfg, out: Path, venv_norm=None):
        super().__init__()
        self.cfg, self.out, self.venv_norm = cfg, out, venv_norm
        self.ckpt_dir = out / "checkpoints"
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        best = out / "best.json"
        self.best = _selection_key(json.loads(best.read_text())) if best.exists() else (np.inf, np.inf)
        self._next_eval = cfg.eval_every
        self._next_ckpt = cfg.checkpoint_every
        self._ckpt_due = False

    def _init_callback(self) -> None:
        # on resume, continue the schedules from the restored step count
        n = self.model.num_timesteps
        if self.cfg.eval_every:
            self._next_eval = (n // self.cfg.eval_every + 1) * self.cfg.eval_every
        if self.cfg.checkpoint_every:
            self._next_ckpt = (n // self.cfg.checkpoint_every + 1) * self.cfg.checkpoint_every

    def save_model(self, path: Path) -> Path:
        """Save the model zip with its config JSON beside it (what ``ppo:<zip>`` reads)."""
        return save_model(self.model, self.cfg, path)

    def evaluate(self, scenario: str | None = None, save: bool = True) -> dict:
        """Leaderboard metrics of the current model on ``eval_episodes`` held-out seeds of
        ``scenario`` (default ``eval_scenario``); ``save=False`` reuses ``eval_current.zip``.
        Scored under the benchmark's rules (``tasks.RULE_OVERRIDES``, whatever the training's
        own penalties were): ``violation_rate`` is the share of episodes that broke one."""
        path = self.out / "eval_current.zip"
        if save:
            self.save_model(path)
        seeds = range(self.cfg.eval_seed, self.cfg.eval_seed + self.cfg.eval_episodes)
        overrides = {**self.cfg.eval_overrides(), **tasks.RULE_OVERRIDES}
        spec = EpisodeSpec(f"ppo:{path}", scenario or self.cfg.eval_scenario, overrides=overrides)
        return summarise_episodes(spec, seeds)

    def _on_step(self) -> bool:
        n = self.model.num_timesteps
        if self.cfg.checkpoint_every and n >= self._next_ckpt:
            while self._next_ckpt <= n:
                self._next_ckpt += self.cfg.checkpoint_every
            self._ckpt_due = True  # taken at the next rollout start, after this rollout's update
        return True

    def _on_rollout_start(self) -> None:
        self._evaluate_if_due()  # first: a crash mid-evaluation resumes from the checkpoint before
        if self._ckpt_due:
            self._ckpt_due = False
            self.checkpoint()

    def _on_training_end(self) -> None:
        self._evaluate_if_due()  # the last update has no rollout after it

    def _evaluate_if_due(self) -> None:
        """Evaluate between rollouts, after the update, once ``eval_every`` steps have passed:
        the weights evaluated have learned from exactly ``num_timesteps`` steps, and that one
        number labels the evaluation everywhere (the ``[eval @ N]`` line, TensorBoard's and
        ``progress.csv``'s step, ``best.json``, the checkpoint of the same step, the curves)."""
        n = self.model.num_timesteps
        if not (self.cfg.eval_every and n >= self._next_eval):
            return
        self._next_eval = (n // self.cfg.eval_every + 1) * self.cfg.eval_every
        s = self.evaluate()
        logged = {
            f"eval/{k}": s[k]
            for k in (
                "pos_rmse_mean",
                "vel_rmse_mean",
                "entropy_mean",
                "efficiency",
                "return_mean",
                "final_formation_err_deg",
                "violation_rate",
            )
        }
        # a model that breaks a rule never displaces one that keeps them (fewer violations first)
        if _selection_key(s) < self.best:
            self.best = _selection_key(s)
            self.cfg.save(self.out / "best_model.json")
            write_bytes(self.out / "best_model.zip", (self.out / "eval_current.zip").read_bytes())
            write_json(self.out / "best.json", {**s, "timesteps": n})
        also = {}
        for name in self.cfg.eval_scenarios()[1:]:
            also[name] = self.evaluate(name, save=False)["pos_rmse_mean"]
            logged[eval_tag(name)] = also[name]
        log_at_step(self.logger, logged, n)
        if self.verbose:
            extra = "".join(f", {k} {v:.2f} m" for k, v in also.items())
            print(
                f"[eval @ {n}] pos RMSE {s['pos_rmse_mean']:.2f} m, {s['violation_rate']:.0%} of episodes "
                f"break a rule (best {self.best[1]:.2f} m at {self.best[0]:.0%}){extra}"
            )

    def checkpoint(self) -> Path:
        """Save ``checkpoints/ppo_<steps>_steps.zip`` (the reward normaliser first, then the zip,
        whose presence marks the checkpoint complete)."""
        n = self.model.num_timesteps
        if self.venv_norm is not None:
            save_with(self.ckpt_dir / f"vecnormalize_{n}_steps.pkl", lambda p: self.venv_norm.save(str(p)))
        return self.save_model(self.ckpt_dir / f"ppo_{n}_steps.zip")


def log_at_step(logger, values: dict, step: int) -> None:
    """Write ``values`` to every log output now, at ``step``, leaving what SB3 has recorded
    for its next dump (the update's ``train/*``) where it was: SB3 would otherwise write
    them at the end of the next rollout, one rollout after the event."""
    pending = [dict(d) for d in (logger.name_to_value, logger.name_to_count, logger.name_to_excluded)]
    for d in (logger.name_to_value, logger.name_to_count, logger.name_to_excluded):
        d.clear()
    try:
        for k, v in values.items():
            logger.record(k, v)
        logger.record(CsvProgress.STEP_KEY, step)
        logger.dump(step=step)
    finally:
        for d, saved in zip((logger.name_to_value, logger.name_to_count, logger.name_to_excluded), pending):
            d.update(saved)


def final_step(start: int, total: int, rollout: int) -> int:
    """The step count a run from ``start`` towards ``total`` ends at: PPO collects whole
    rollouts of ``rollout`` steps, and stops at the first rollout end at or past ``total``."""
    if rollout <= 0:
        raise ValueError(f"a rollout has at least one step, got rollout={rollout!r}")
    return start + max(0, -(-(total - start) // rollout)) * rollout


class StepProgressBar(BaseCallback):
    """A progress bar of the model's own step count (what the logs, checkpoints and curves say),
    from where the run starts (a resumed one from its checkpoint) to where PPO really stops
    (whole rollouts: :func:`final_step`); says so when that is past ``--total-timesteps``."""

    def __init__(self, file=None):
        super().__init__()
        self.file = file
        self.pbar = None
        self.start = self.end = 0

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        self.start = int(self.model.num_timesteps)
        total = int(self.locals["total_timesteps"])  # SB3 has added the resumed steps to it
        rollout = int(self.model.n_steps * self.model.n_envs)
        self.end = final_step(self.start, total, rollout)
        out = self.file or sys.stderr
        if self.end != total:
            print(
                f"training to {self.end} timesteps: PPO collects whole rollouts of {rollout}, "
                f"the first to end at or past --total-timesteps {total}",
                file=out,
            )
        self.pbar = tqdm(total=self.end, initial=self.start, unit="steps", file=out, dynamic_ncols=True)

    def _on_step(self) -> bool:
        self.pbar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.pbar.refresh()
        self.pbar.close()


#: Hyperparameters a checkpoint zip carries (plain JSON in its ``data``) that must equal the run's
#: config: PPO.load restores them from the zip, so a crafted or foreign checkpoint would otherwise
#: continue with its own (n_epochs = 1e7 hangs the resume; gamma = 5 trains nonsense)
CHECKED_HYPERPARAMETERS = (
    "gamma",
    "gae_lambda",
    "n_steps",
    "batch_size",
    "n_epochs",
    "ent_coef",
    "vf_coef",
    "max_grad_norm",
    "learning_rate",
)


def _loadable(path: Path, cfg=None) -> str | None:
    """None if ``path`` is a complete SB3 zip uavtrack loads (and, given the run's ``cfg``, one
    whose hyperparameters are the run's); otherwise why not."""
    try:
        with zipfile.ZipFile(path) as z:
            bad = z.testzip()
            data = json.loads(z.read("data")) if bad is None else None
        if bad is not None:
            return f"corrupt member {bad}"
        safe_custom_objects(path)
    except (OSError, zipfile.BadZipFile, ValueError, KeyError, UnicodeDecodeError) as e:
        return str(e)
    if cfg is not None:
        for key in CHECKED_HYPERPARAMETERS:
            want, got = getattr(cfg, key), data.get(key)
            if isinstance(got, dict) or got is None:
                return f"its {key} is not stored as a plain number ({str(got)[:60]})"
            if not (isinstance(got, (int, float)) and not isinstance(got, bool) and float(got) == float(want)):
                return f"its {key}={got!r} is not the run's {key}={want!r} (config.json)"
    return None


def _steps(p: Path) -> int:
    try:
        return int(p.stem.split("_")[1])
    except (IndexError, ValueError):
        return -1


def latest_checkpoint(out: Path, cfg=None, exclude=()) -> tuple[Path, Path | None] | None:
    """The newest *loadable* checkpoint zip in ``out/checkpoints`` and its normaliser, if any.

    A checkpoint that does not load (a zero-byte or truncated zip from a killed save, or a
    file that is not a model), or, given the run's ``cfg``, one whose hyperparameters differ from
    it (``CHECKED_HYPERPARAMETERS``), is skipped with a warning, and the next older one is tried;
    ``exclude``: checkpoints already found not to load.
    """
    zips = sorted(
        (p for p in (Path(out) / "checkpoints").glob("ppo_*_steps.zip") if _steps(p) >= 0), key=_steps, reverse=True
    )
    for z in zips:
        if z in exclude:
            continue
        why = _loadable(z, cfg)
        if why is not None:
            warnings.warn(f"skipping checkpoint {z} that does not load: {why}", stacklevel=2)
            print(f"--resume: skipping {z.name} (does not load: {why})", file=sys.stderr)
            continue
        norm = z.parent / f"vecnormalize_{_steps(z)}_steps.pkl"
        return z, (norm if norm.exists() else None)
    return None


class CsvProgress(BaseCallback):
    """Writes every logged value to ``progress.csv`` in the run folder, beside TensorBoard's log.

    One row per rollout (SB3's log dump, and an evaluation logged at the same step merged into
    it), one column per key (the union over the run; a
    key missing from a row is empty), ``time/total_timesteps`` first. The file is rewritten
    atomically at each dump (a few hundred rows at most for our budgets), so it is never half a
    row; on ``--resume`` the rows up to the checkpoint's step count are kept and the rest (the
    crashed part the checkpoint did not keep) are dropped, so the log's steps are the model's.
    """

    STEP_KEY = "time/total_timesteps"

    def __init__(self, path: Path):
        super().__init__()
        self.path = Path(path)
        self.rows: list[dict] = []

    def _init_callback(self) -> None:
        import csv

        from stable_baselines3.common.logger import KVWriter

        if self.path.exists():
            with open(self.path, newline="", encoding="utf-8") as f:
                kept = [r for r in csv.DictReader(f) if _as_steps(r.get(self.STEP_KEY)) <= self.model.num_timesteps]
            self.rows = [{k: v for k, v in r.items() if v not in ("", None)} for r in kept]
        owner = self

        class _Writer(KVWriter):
            def write(self, key_values, key_excluded, step=0):
                row = {k: v for k, v in key_values.items() if not _excluded(key_excluded.get(k))}
                row = {k: v for k, v in row.items() if isinstance(v, (int, float, np.integer, np.floating, str))}
                last = owner.rows[-1] if owner.rows else {}
                if CsvProgress.STEP_KEY in row and _as_steps(last.get(CsvProgress.STEP_KEY)) == _as_steps(
                    row[CsvProgress.STEP_KEY]
                ):
                    last.update(row)  # an evaluation logged at its rollout's step: the same row
                else:
                    owner.rows.append(row)
                owner.flush()

            def close(self):
                pass

        self.model.logger.output_formats.append(_Writer())
        self.flush()

    def flush(self) -> None:
        """Rewrite ``progress.csv`` from the rows so far (atomically)."""
        import csv
        import io

        keys = sorted({k for r in self.rows for k in r} - {self.STEP_KEY})
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow([self.STEP_KEY, *keys])
        for r in self.rows:
            w.writerow([r.get(self.STEP_KEY, ""), *(r.get(k, "") for k in keys)])
        write_bytes(self.path, buf.getvalue().encode("utf-8"))

    def _on_step(self) -> bool:
        return True


def _as_steps(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("inf")  # a row without a step count is not known to be before the checkpoint


def _excluded(formats) -> bool:
    # SB3 marks a value meant only for some outputs (e.g. "tensorboard") with the formats it skips
    return formats is not None and ("csv" in formats if isinstance(formats, tuple) else formats == "csv")
