"""The MARL study of issue 27 (item 4): MAPPO, IPPO, MASAC and MADDPG (BenchMARL) against SB3 PPO and the
paper's scripted laws on approach-2, approach-3, approach-4 and maneuver-3, three training seeds
each at one fixed budget, scored by the leaderboard on its held-out seeds (docs/marl.md).

    .venv/benchmarl/bin/python -m training.marl_study                   # everything (~55 min here, see below)
    .venv/benchmarl/bin/python -m training.marl_study --phase report    # docs/marl.md's tables + figures (s)

**How long.** Measured on the shared 2-core VM (load 3-7 from other jobs): the 60 trainings
took 3035 s (50.5 min) one after another (median per run, process start to end: MAPPO and IPPO
50 s, MADDPG 53 s, MASAC 80 s, SB3 PPO 15 s), the scripted levels 24 s, the four leaderboard
rounds 131 s, the trajectories 8 s; ``--phase report`` alone takes seconds. Each training is one process on
one thread (``OMP_NUM_THREADS=1``, ``torch.set_num_threads(1)``), run sequentially; the
phases resume: a run whose record is in ``docs/marl/runs.json`` is not trained again.

Phases (``--phase all`` runs them in this order):

- ``train``: every (task, learner, seed) to ``FRAMES`` team decisions (``FRAMES * N`` agent
  steps), BenchMARL runs in this interpreter's venv (``.venv/benchmarl``), SB3 PPO with
  ``--sb3-python`` (``.venv/bin/python``: SB3's trainer logs to TensorBoard). Run folders go to
  ``--runs`` (``runs/marl_study``, not committed); each run's budget, wall time and learning
  curve go to ``docs/marl/runs.json``.
- ``levels``: the scripted laws' levels of the curves' two quantities (training return, mean
  position error over the episode) on the training scenario and training seeds 0..15.
- ``evaluate``: one leaderboard round per task (``--episodes`` held-out seeds from 200 000, the
  same for every policy): the scripted laws, the shipped ``ppo:ppo_general`` (a reference
  trained far longer), and every run; the per-policy summary goes to ``docs/marl/results.csv``
  and the per-episode headline to ``docs/marl/episodes.csv``.
- ``tracks``: the first held-out episode of feedback guidance and each learner's best run per task
  (UAV paths about the true target, every 20 s) to ``docs/marl/tracks.json``.
- ``report``: the figures (``docs/marl/curves.png``, ``docs/marl/tracks.png``) and the tables
  between the ``<!-- study:begin -->`` / ``<!-- study:end -->`` markers of ``docs/marl.md``,
  from the committed records only.

Every learner sees the same training scenario: the task's scenario and both rules, one decision
every 10 s (``action_repeat=10``, 150 decisions an episode), the ``info_gain`` team reward with
the penalties ``training.train_ppo`` documents for the rules, sized to that reward
(``keepout_radius=16000``, ``keepout_penalty=0.05``, ``arrival_penalty=0.01``); 16 envs, one episode each per batch of 2400
team decisions. BenchMARL's algorithms and MLPs keep their own YAML defaults except the
learning rate (3e-4, SB3's) and the batch schedule; SB3 PPO keeps ``training.train_ppo``'s.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs" / "marl"
PAGE = ROOT / "docs" / "marl.md"

TASKS = ("approach-2", "approach-3", "approach-4", "maneuver-3")
BENCHMARL = ("mappo", "ippo", "masac", "maddpg")
LEARNERS = (*BENCHMARL, "sb3_ppo")
SEEDS = (0, 100, 200)  # training envs seed+0..15: disjoint streams per seed
SCRIPTED = ("feedback", "rho", "lgvf")
REFERENCE_MODEL = "ppo:ppo_general"

N_ENVS = 16
DECISIONS = 150  # one 1500 s episode at action_repeat 10
BATCH = N_ENVS * DECISIONS  # team decisions per batch: one episode per env
ITERATIONS = 15
FRAMES = BATCH * ITERATIONS  # the budget, in team decisions (agent steps: FRAMES * N)

#: the training scenario's fields on top of the task's (scenario + both rules)
#: (penalties sized to the info_gain reward, ~0.006 a step: a UAV inside 16 km costs 0.05 a step, one
#: outside its corridor 0.01 per km and step, so a violating episode's return is far below any other)
SHAPING = {"action_repeat": 10, "reward": "info_gain", "keepout_radius": 16000.0, "keepout_penalty": 0.05,
           "arrival_penalty": 0.01}  # fmt: skip
#: BenchMARL experiment fields on top of training/configs/benchmarl/experiment.yaml
BENCHMARL_SETS = {
    "max_n_frames": FRAMES,
    "lr": 3e-4,
    "evaluation": False,
    "on_policy_collected_frames_per_batch": BATCH,
    "on_policy_n_envs_per_worker": N_ENVS,
    "on_policy_minibatch_size": 600,
    "on_policy_n_minibatch_iters": 10,
    "off_policy_collected_frames_per_batch": BATCH,
    "off_policy_n_envs_per_worker": N_ENVS,
    "off_policy_n_optimizer_steps": 100,
    "off_policy_train_batch_size": 256,
    "off_policy_memory_size": 100_000,
}


def _n_uavs(task: str) -> int:
    from baselines import tasks
    from uavtrack_env import scenarios

    t = tasks.get(task)
    return scenarios.get(t.scenario, **t.scenario_overrides()).n_uavs


def _write_json(path: Path, data, indent: int | None = 1) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(data, indent=indent, separators=None if indent else (",", ":")) + "\n")
    os.replace(tmp, path)


def _save_png(fig, path: Path) -> None:
    """The figure as a small PNG: 64-colour palette, optimised."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=72)
    buf.seek(0)
    Image.open(buf).convert("RGB").quantize(64).save(path, optimize=True)


def _load_runs() -> dict:
    p = DOCS / "runs.json"
    return json.loads(p.read_text()) if p.exists() else {"budget": {}, "runs": []}


def _key(r) -> tuple:
    return (r["task"], r["learner"], r["seed"])


def _env() -> dict:
    return {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


def _read_csv_series(path: Path) -> list[float]:
    return [float(row[1]) for row in csv.reader(path.open()) if row]


def train_benchmarl(task: str, algo: str, seed: int, out: Path) -> dict:
    """One BenchMARL run in a subprocess (one thread); its card and curve."""
    sets = [f"--set={k}={v}" for k, v in BENCHMARL_SETS.items()]
    task_sets = [f"--task-set={k}={v}" for k, v in SHAPING.items()]
    argv = ["--algorithm", algo, "--task", task, "--seed", str(seed), "--out", str(out), *sets, *task_sets]
    code = (
        "import sys, torch; torch.set_num_threads(1); torch.set_num_interop_threads(1)\n"
        "from training.benchmarl_train import main; main(sys.argv[1:])"
    )
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code, *argv], cwd=ROOT, env=_env(), check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    card_path = next(out.glob("*/uavtrack_card.json"))
    card = json.loads(card_path.read_text())
    scalars = next(card_path.parent.glob("*/scalars"))
    frames = _read_csv_series(scalars / "counters_total_frames.csv")
    n = card["n_uavs"]
    return {
        "frames": card["frames"],
        "agent_steps": card["agent_steps"],
        "train_s": card["wall_s"],
        "wall_s": round(wall, 1),
        "spec": f"benchmarl:{card_path.parent}",
        "curve": {
            "agent_steps": [int(f) * n for f in frames],
            "return": _read_csv_series(scalars / "collection_uav_reward_episode_reward_mean.csv"),
            "position_error_m": _read_csv_series(scalars / "collection_info_position_error.csv"),
        },
    }


def _rule_sets(task: str) -> list[str]:
    from baselines import tasks

    t = tasks.get(task)
    keep = {k: v for k, v in SHAPING.items() if k not in ("action_repeat", "reward")}
    return [f"{k}={v}" for k, v in {**t.scenario_overrides(), **keep}.items()]


def train_sb3(task: str, seed: int, out: Path, python: str) -> dict:
    """``training.train_ppo`` at the same budget in agent steps (a subprocess, one thread)."""
    from baselines import tasks

    n = _n_uavs(task)
    t = tasks.get(task)
    argv = [
        python, "-m", "training.train_ppo", "--scenario", t.scenario, "--eval-scenario", t.scenario,
        "--action-repeat", str(SHAPING["action_repeat"]), "--reward", SHAPING["reward"], "--seed", str(seed),
        "--total-timesteps", str(FRAMES * n), "--num-envs", str(N_ENVS), "--n-steps", str(DECISIONS),
        "--eval-every", "0", "--checkpoint-every", "0", "--torch-threads", "1", "--no-progress",
        "--out", str(out), "--set", *_rule_sets(task),
    ]  # fmt: skip
    t0 = time.perf_counter()
    res = subprocess.run(argv, cwd=ROOT, env=_env(), check=True, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    m = re.search(r"trained to (\d+) timesteps in ([\d.]+) s", res.stdout + res.stderr)
    rows = list(csv.DictReader((out / "progress.csv").open()))
    steps = int(rows[-1]["time/total_timesteps"])
    return {
        "frames": steps // n,
        "agent_steps": steps,
        "train_s": float(m.group(2)) if m else None,
        "wall_s": round(wall, 1),
        "spec": f"ppo:{out / 'final_model.zip'}",
        "curve": {
            "agent_steps": [int(r["time/total_timesteps"]) for r in rows],
            "return": [float(r["rollout/ep_rew_mean"]) for r in rows],
            "position_error_m": [float(r["tracking/position_error_m"]) for r in rows],
        },
    }


def phase_train(args) -> None:
    DOCS.mkdir(parents=True, exist_ok=True)
    data = _load_runs()
    data["budget"] = {
        "frames": FRAMES,
        "batch_frames": BATCH,
        "iterations": ITERATIONS,
        "n_envs": N_ENVS,
        "agent_steps": {t: FRAMES * _n_uavs(t) for t in TASKS},
        "shaping": SHAPING,
        "benchmarl_sets": BENCHMARL_SETS,
    }
    done = {_key(r) for r in data["runs"]}
    todo = [(t, a, s) for s in SEEDS for t in TASKS for a in LEARNERS if (t, a, s) not in done]
    for i, (task, learner, seed) in enumerate(todo):
        out = Path(args.runs).resolve() / task / f"{learner}_s{seed}"
        if out.exists():
            import shutil

            shutil.rmtree(out)
        out.mkdir(parents=True)
        print(f"[{i + 1}/{len(todo)}] {task} {learner} seed {seed} ...", end=" ", flush=True)
        if learner == "sb3_ppo":
            rec = train_sb3(task, seed, out, args.sb3_python)
        else:
            rec = train_benchmarl(task, learner, seed, out)
        print(f"{rec['agent_steps']} agent steps in {rec['wall_s']} s", flush=True)
        data["runs"].append({"task": task, "learner": learner, "seed": seed, **rec})
        _write_json(DOCS / "runs.json", data)


def _team_return_and_error(policy_name: str, task: str, seeds) -> tuple[float, float]:
    """A scripted law on the training scenario: the mean team return and the mean position error
    over the episode sampled at every decision (what the learners' curves show)."""
    from baselines import make_policy, tasks
    from uavtrack_env import World, scenarios

    t = tasks.get(task)
    # the learners' reward and penalties, the law's own decision interval (every step)
    shaping = {k: v for k, v in SHAPING.items() if k != "action_repeat"}
    sc = scenarios.get(t.scenario, **t.scenario_overrides(shaping))
    world = World(sc, num_envs=len(seeds))
    world.reset(seeds=list(seeds))
    policy = make_policy(policy_name, world)
    policy.reset(seed=seeds[0])
    ret, err = np.zeros(len(seeds)), []
    while not world.truncated.all():
        ret += world.act(policy.act_batch(world.team(), None))
        d = world.estimate_xy - world.target_xy
        err.append(np.hypot(d[:, 0], d[:, 1]).mean())
    return float(ret.mean()), float(np.mean(err))


def phase_levels(args) -> None:
    seeds = list(range(N_ENVS))
    levels = {}
    for task in TASKS:
        levels[task] = {}
        for p in SCRIPTED:
            r, e = _team_return_and_error(p, task, seeds)
            levels[task][p] = {"return": r, "position_error_m": e}
        print(task, levels[task], flush=True)
    _write_json(DOCS / "levels.json", {"seeds": [seeds[0], seeds[-1]], "shaping": SHAPING, "levels": levels})


def phase_evaluate(args) -> None:
    data = _load_runs()
    rows, eps = [], []
    for task in TASKS:
        runs = [r for r in data["runs"] if r["task"] == task]
        specs = [*SCRIPTED, REFERENCE_MODEL, *(r["spec"] for r in runs)]
        out = Path(args.runs).resolve() / "leaderboard" / task
        argv = [sys.executable, "-m", "baselines.leaderboard", "--task", task, "--policies", *specs,
                "--episodes", str(args.episodes), "--workers", "1", "--backend", "serial", "--out", str(out),
                "--no-progress", "--no-figures"]  # fmt: skip
        t0 = time.perf_counter()
        subprocess.run(argv, cwd=ROOT, env=_env(), check=True, stdout=subprocess.DEVNULL)
        print(f"{task}: leaderboard of {len(specs)} policies in {time.perf_counter() - t0:.0f} s", flush=True)
        lb = json.loads((out / "leaderboard.json").read_text())
        labels = lb["config"]["labels"]
        who = {spec: ("scripted", spec, None) for spec in SCRIPTED}
        who[REFERENCE_MODEL] = ("reference", "ppo_general", None)
        for r in runs:
            who[r["spec"]] = ("learned", r["learner"], r["seed"])
        for spec, (kind, name, seed) in who.items():
            s = lb["summary"][task][labels[spec]]
            rows.append({
                "task": task, "kind": kind, "policy": name, "seed": "" if seed is None else seed,
                "mean_pos_error_m": s["headline_mean"], "lo": s["headline_lo"], "hi": s["headline_hi"],
                "vs_feedback": s.get("vs_ref_diff"), "vs_lo": s.get("vs_ref_lo"), "vs_hi": s.get("vs_ref_hi"),
                "keepout_violations": s["standoff_violations"], "arrival_violations": s["arrival_violations"],
                "episodes": s["trials"], "min_range_km": s["min_range_min_m"] / 1e3,
                "min_range_mean_km": s["min_range_mean_m"] / 1e3, "rank": s["rank"], "excluded": s["excluded"],
            })  # fmt: skip
            for e in lb["episodes"][task][labels[spec]]:
                eps.append((task, name, "" if seed is None else seed, e["seed"], round(e["headline"], 4),
                            int(e["standoff_violation"]), int(e["arrival_violation"]), round(e["min_range_m"])))  # fmt: skip
    with (DOCS / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    with gzip.open(DOCS / "episodes.csv.gz", "wt", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "policy", "train_seed", "episode_seed", "mean_pos_error_m", "keepout", "arrival",
                    "min_range_m"])  # fmt: skip
        w.writerows(eps)
    meta = {"episodes": args.episodes, "first_seed": 200_000, "rules": "the leaderboard's (violators unranked)"}
    _write_json(DOCS / "evaluation.json", meta)


def _results() -> list[dict]:
    with (DOCS / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k in ("mean_pos_error_m", "lo", "hi", "min_range_km", "min_range_mean_km"):
            r[k] = float(r[k])
        for k in ("vs_feedback", "vs_lo", "vs_hi"):
            r[k] = float(r[k]) if r[k] not in ("", "None") else None
        for k in ("keepout_violations", "arrival_violations", "episodes"):
            r[k] = int(r[k])
        r["excluded"] = r["excluded"] == "True"
    return rows


def _best_runs(rows) -> dict:
    """Per task and learner, the run the leaderboard would pick: fewest violating episodes, then
    the lowest mean error."""
    best = {}
    for r in rows:
        if r["kind"] != "learned":
            continue
        k = (r["task"], r["policy"])
        key = (r["keepout_violations"] + r["arrival_violations"], r["mean_pos_error_m"])
        if k not in best or key < best[k][0]:
            best[k] = (key, r)
    return {k: v[1] for k, v in best.items()}


def phase_tracks(args) -> None:
    from baselines import tasks
    from baselines.evaluation import EpisodeSpec, run_episodes

    data, rows = _load_runs(), _results()
    specs = {(r["task"], r["learner"], r["seed"]): r["spec"] for r in data["runs"]}
    best = _best_runs(rows)
    out = {}
    for task in TASKS:
        t = tasks.get(task)
        out[task] = {}
        fly = [("feedback", "feedback")]
        for learner in LEARNERS:
            if (task, learner) in best:
                b = best[(task, learner)]
                fly.append((f"{learner} (seed {b['seed']})", specs[(task, learner, int(b["seed"]))]))
        for label, spec in fly:
            res = run_episodes(EpisodeSpec(spec, t.scenario, overrides=t.scenario_overrides()), [200_000])
            tr = res["tracks"]
            rel = tr["uav"][::20] - tr["truth"][::20, None, :]
            out[task][label] = np.round(rel / 1e3, 1).tolist()
    _write_json(DOCS / "tracks.json", {"episode_seed": 200_000, "every_s": 20, "unit": "km from the true target",
                                       "tracks": out}, indent=None)  # fmt: skip


def _fmt_ci(m, lo, hi) -> str:
    return f"{m:.2f} [{lo:.2f}, {hi:.2f}]"


def _fmt_d(r) -> str:
    if r["vs_feedback"] is None:
        return "(reference)"
    return f"{r['vs_feedback']:+.2f} [{r['vs_lo']:+.2f}, {r['vs_hi']:+.2f}]"


def _episode_headlines() -> dict:
    """``(task, policy, train seed) -> (episode seeds, headlines)`` from ``episodes.csv.gz``."""
    out = {}
    with gzip.open(DOCS / "episodes.csv.gz", "rt") as f:
        for r in csv.DictReader(f):
            k = (r["task"], r["policy"], r["train_seed"])
            out.setdefault(k, ([], []))
            out[k][0].append(int(r["episode_seed"]))
            out[k][1].append(float(r["mean_pos_error_m"]))
    return out


def _paired(eps, task, a: tuple, b: tuple) -> str:
    """The paired difference ``a - b`` on the task's episodes, with the leaderboard's bootstrap."""
    from baselines import stats

    (sa, va), (sb, vb) = eps[(task, *a)], eps[(task, *b)]
    d = stats.paired(va, vb, seeds=sa, reference_seeds=sb).diff
    return f"{d.mean:+.2f} [{d.lo:+.2f}, {d.hi:+.2f}]"


def summary_table() -> str:
    """Per task and learner: how many of its runs kept the rules on every held-out episode, and
    the best of those against LGVF and RHO (paired, on the same seeds)."""
    rows, eps = _results(), _episode_headlines()
    lines = [
        "| task | learner | runs within the rules (of 3) | best such run: mean pos error [m] (95 % CI) "
        "| Δ vs LGVF [m] | Δ vs RHO [m] |",
        "|---|---|---|---|---|---|",
    ]
    for task in TASKS:
        for name in (*SCRIPTED, "ppo_general"):
            r = next(r for r in rows if r["task"] == task and r["policy"] == name and r["kind"] != "learned")
            ok = "yes" if not r["excluded"] else "no"
            vs = [_paired(eps, task, (name, ""), (ref, "")) if ref != name else "–" for ref in ("lgvf", "rho")]
            label = name if name != "ppo_general" else "ppo_general (shipped)"
            lines.append(
                f"| {task} | {label} | {ok} | {_fmt_ci(r['mean_pos_error_m'], r['lo'], r['hi'])} | {vs[0]} | {vs[1]} |"
            )
        for learner in LEARNERS:
            runs = [r for r in rows if r["task"] == task and r["policy"] == learner]
            ok = [r for r in runs if not r["excluded"]]
            if not ok:
                lines.append(f"| {task} | {learner} | 0 | – | – | – |")
                continue
            b = min(ok, key=lambda r: r["mean_pos_error_m"])
            vs = [_paired(eps, task, (learner, b["seed"]), (ref, "")) for ref in ("lgvf", "rho")]
            lines.append(
                f"| {task} | {learner} | {len(ok)} | {_fmt_ci(b['mean_pos_error_m'], b['lo'], b['hi'])} "
                f"(seed {b['seed']}) | {vs[0]} | {vs[1]} |"
            )
    return "\n".join(lines)


def render_tables() -> str:
    data, rows = _load_runs(), _results()
    ev = json.loads((DOCS / "evaluation.json").read_text())
    b = data["budget"]
    lines = []
    walls = {}
    for r in data["runs"]:
        walls.setdefault(r["learner"], []).append(r["wall_s"])
    total = sum(sum(v) for v in walls.values())
    lines += [
        f"**Budget**: {b['frames']:,} team decisions per run ({b['iterations']} batches of {b['batch_frames']:,}: "
        f"{b['n_envs']} envs, one 1500 s episode each), i.e. "
        + ", ".join(f"{v:,} agent steps on {k}" for k, v in b["agent_steps"].items())
        + f". Wall time of the {len(data['runs'])} trainings, one process on one thread each, one after another: "
        f"{total / 60:.1f} min in all; per run (process start to end, median [min, max]):",
        "",
        "| learner | runs | wall time per run [s] |",
        "|---|---|---|",
    ]
    for k in LEARNERS:
        if k in walls:
            v = np.array(walls[k])
            lines.append(f"| {k} | {len(v)} | {np.median(v):.0f} [{v.min():.0f}, {v.max():.0f}] |")
    lines += [
        "",
        f"Scored by `baselines.leaderboard` on {ev['episodes']} held-out seeds per task (from {ev['first_seed']:,}, "
        "the same for every policy), under its rules: a policy with a UAV inside 15 km of the true target, "
        "or outside its arrival corridor, in any episode is listed but not ranked (✗). Δ is the paired "
        "difference to feedback guidance on the same seeds; every interval is the leaderboard's 95 % one.",
        "",
        "### Summary",
        "",
        "Within the rules: no violating episode among the 50 (what the leaderboard ranks). "
        "Δ: the paired difference on the same 50 seeds (`baselines.stats.paired`, the leaderboard's "
        "bootstrap), negative = lower error than the law it is compared with.",
        "",
        summary_table(),
        "",
        "### Every run",
        "",
    ]
    for task in TASKS:
        tr = sorted([r for r in rows if r["task"] == task], key=lambda r: (r["excluded"], r["mean_pos_error_m"]))
        lines += [
            f"### {task}",
            "",
            "| rank | policy | train seed | mean pos error [m] (95 % CI) | Δ vs feedback [m] (95 % CI) "
            "| violating episodes (keep-out / arrival) | closest range [km] (min / mean) |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in tr:
            rank = "✗" if r["excluded"] else r["rank"]
            name = r["policy"] if r["kind"] != "reference" else "ppo_general (shipped, 4 M steps)"
            viol = f"{r['keepout_violations']} / {r['arrival_violations']} of {r['episodes']}"
            lines.append(
                f"| {rank} | {name} | {r['seed']} | {_fmt_ci(r['mean_pos_error_m'], r['lo'], r['hi'])} | {_fmt_d(r)} "
                f"| {viol} | {r['min_range_km']:.1f} / {r['min_range_mean_km']:.1f} |"
            )
        lines.append("")
    return "\n".join(lines)


def plot_curves() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = _load_runs()
    levels = json.loads((DOCS / "levels.json").read_text())["levels"]
    colors = {"mappo": "C0", "ippo": "C1", "masac": "C2", "sb3_ppo": "C3", "maddpg": "C4"}
    lstyle = {"feedback": "--", "rho": ":", "lgvf": "-."}
    fig, axes = plt.subplots(2, len(TASKS), figsize=(4 * len(TASKS), 6.2), sharex="col", squeeze=False)
    for j, task in enumerate(TASKS):
        for i, q in enumerate(("return", "position_error_m")):
            ax = axes[i, j]
            for learner in LEARNERS:
                runs = [r for r in data["runs"] if r["task"] == task and r["learner"] == learner]
                for k, r in enumerate(runs):
                    c = r["curve"]
                    ax.plot(np.array(c["agent_steps"]) / 1e3, c[q], color=colors[learner], lw=1, alpha=0.8,
                            label=learner if k == 0 else None)  # fmt: skip
            for p, lv in levels[task].items():
                ax.axhline(lv[q], color="k", ls=lstyle[p], lw=0.9, label=p)
            if q == "position_error_m":
                ax.set_yscale("log")
                ax.set_xlabel("agent steps [k]")
            else:
                ax.set_yscale("symlog", linthresh=10)
                ax.set_title(task)
            if j == 0:
                ax.set_ylabel("training return per episode" if q == "return" else "mean position error [m]")
    axes[0, 0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    _save_png(fig, DOCS / "curves.png")
    plt.close(fig)


def plot_tracks() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tracks = json.loads((DOCS / "tracks.json").read_text())["tracks"]
    fig, axes = plt.subplots(1, len(TASKS), figsize=(4 * len(TASKS), 4.2), squeeze=False)
    axes = axes[0]
    colors = ["k", "C0", "C1", "C2", "C4", "C3"]
    for ax, task in zip(axes, TASKS):
        for c, (label, tr) in zip(colors, tracks[task].items()):
            a = np.array(tr)
            for n in range(a.shape[1]):
                ax.plot(a[:, n, 0], a[:, n, 1], color=c, lw=1, label=label if n == 0 else None)
        th = np.linspace(0, 2 * np.pi, 200)
        ax.fill(15 * np.cos(th), 15 * np.sin(th), color="r", alpha=0.15, label="keep-out (15 km)")
        ax.plot(0, 0, "r+")
        ax.set_aspect("equal")
        ax.set_title(f"{task}, seed 200000")
        ax.legend(fontsize=6, loc="best")
        ax.set_xlabel("x from target [km]")
    axes[0].set_ylabel("y from target [km]")
    fig.tight_layout()
    _save_png(fig, DOCS / "tracks.png")
    plt.close(fig)


def phase_report(args) -> None:
    plot_curves()
    if (DOCS / "tracks.json").exists():
        plot_tracks()
    text = PAGE.read_text()
    begin, end = "<!-- study:begin -->", "<!-- study:end -->"
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    PAGE.write_text(f"{head}{begin}\n{render_tables()}\n{end}{tail}")
    print(f"wrote {PAGE}, {DOCS / 'curves.png'}", flush=True)


PHASES = {"train": phase_train, "levels": phase_levels, "evaluate": phase_evaluate, "tracks": phase_tracks,
          "report": phase_report}  # fmt: skip


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m training.marl_study", description=__doc__.split("\n\n")[0])
    p.add_argument("--phase", choices=["all", *PHASES], action="append", help="repeatable (default: all)")
    p.add_argument("--runs", default="runs/marl_study", help="where the run folders and leaderboards go")
    p.add_argument("--sb3-python", default=str(ROOT / ".venv" / "bin" / "python"), help="the venv of SB3 PPO")
    p.add_argument("--episodes", type=int, default=50, help="held-out episodes per task and policy")
    a = p.parse_args(argv)
    phases = [x for x in a.phase or [] if x != "all"] or list(PHASES)
    import torch

    torch.set_num_threads(1)
    for ph in phases:
        t0 = time.perf_counter()
        PHASES[ph](a)
        print(f"phase {ph}: {time.perf_counter() - t0:.0f} s", flush=True)


if __name__ == "__main__":
    main()
