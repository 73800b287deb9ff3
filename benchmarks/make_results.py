"""Run every benchmark and write benchmarks/RESULTS.md (what ``make bench`` does).

Each benchmark runs in its own interpreter (so one's imports and thread pools cannot slow
another), prints its table and writes benchmarks/results/<name>.json; this script then
renders RESULTS.md from those JSON files: every figure beside its peer's from the same run,
the target, met or missed and by how much, and the profile hot spots of missed targets.

    python benchmarks/make_results.py                 # full run -> benchmarks/RESULTS.md
    python benchmarks/make_results.py --quick         # smoke run -> benchmarks/results/quick/RESULTS.md
    python benchmarks/make_results.py --only parallel vector
    python benchmarks/make_results.py --render-only   # re-render from the JSON files
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common  # noqa: E402

BENCHES = ["parallel", "vector", "cost", "torchrl", "ppo", "latency", "reproduce", "before_after"]
#: rendered when their JSON exists, run only when named (``--only ppo_scaling``: up to ~75 min;
#: ``--only suite``: the leaderboard suite, ~20 min, or its recorded wall time: bench_suite.py)
OPTIONAL = ["ppo_scaling", "suite", "network"]
#: benchmarks that need another venv's interpreter (torchrl conflicts with nothing here, but keeps
#: .venv's torch the only one `make test` sees): run with it where it exists, else skipped
INTERPRETERS = {"torchrl": common.ROOT / ".venv" / "marl" / "bin" / "python"}
TITLES = {
    "parallel": "1. Single-env PettingZoo step rate",
    "vector": "2. Batched throughput",
    "ppo": "3. PPO training throughput",
    "latency": "4. Policy decision latency",
    "reproduce": "5. Paper reproduction wall time",
    "before_after": "Before and after the compiled step, in the same run",
    "ppo_scaling": "6. PPO batch geometry: throughput and time to level",
    "torchrl": "7. The batched TorchRL env against VMAS's TorchRL env",
    "cost": "8. Cost of one env-step beside its floor",
    "suite": "9. The leaderboard suite's wall time",
    "network": "10. The cost of a lossy network",
}


def run_all(names, quick: bool, extra: dict[str, list[str]]) -> dict:
    walls = {}
    for n in names:
        python = INTERPRETERS.get(n, Path(sys.executable))
        if not python.exists():
            why = f"{python.relative_to(common.ROOT)} not found (`make test-marl` builds it)"
            print(f"\n=== {TITLES[n]}: skipped, {why}", flush=True)
            walls[n] = {"wall_s": 0.0, "returncode": None, "skipped": why}
            continue
        cmd = [str(python), str(common.HERE / f"bench_{n}.py")] + (["--quick"] if quick else []) + extra.get(n, [])
        print(
            f"\n=== {TITLES[n]}: {' '.join(Path(c).name if i == 1 else c for i, c in enumerate(cmd[1:], 1))}",
            flush=True,
        )
        t0 = time.perf_counter()
        rc = subprocess.call(cmd, cwd=common.ROOT)
        walls[n] = {"wall_s": time.perf_counter() - t0, "returncode": rc}
        if rc != 0:
            print(f"!!! bench_{n}.py exited {rc}", flush=True)
    return walls


# -- rendering ---------------------------------------------------------------------------
def f0(x):
    return common.fmt(x, 0)


def verdict(t: dict | None) -> str:
    if not t:
        return "-"
    if t["met"]:
        return "**met**"
    s = t.get("shortfall_factor")
    if s is None or s != s:
        return "**missed**"
    if t["higher_is_better"]:
        return f"**missed** (needs {s:.2f}x)"
    return f"**missed** ({s:.2f}x over)"


def hot_spots(prof: dict | None, n: int = 8, title: str = "") -> list[str]:
    if not prof:
        return []
    md = [
        f"Profile{(' of ' + title) if title else ''} (pyinstrument, {prof['total_s']:.2f} s sampled"
        + (f"; full text: `{prof['text']}`" if prof.get("text") else "")
        + "):",
        "",
    ]
    md.append(
        "- self time by package: "
        + ", ".join(f"{h['function']} {h['percent']:.0f} %" for h in prof.get("by_package", [])[:6])
    )
    md += ["", "| project function (incl. the library calls below it) | share |", "|---|---|"]
    md += [f"| `{h['function']}` | {h['percent']:.1f} % |" for h in prof.get("project", [])[:n]]
    md += ["", "| hottest self time (any code) | share |", "|---|---|"]
    md += [f"| `{h['function']}` | {h['percent']:.1f} % |" for h in prof.get("self", [])[:n]]
    return md + [""]


def machine_line(m: dict) -> str:
    th = m.get("threads", {})
    return (
        f"load {m.get('loadavg_start')} -> {m.get('loadavg_end')}; torch threads: {th.get('torch_num_threads')}, "
        f"OMP_NUM_THREADS={th.get('OMP_NUM_THREADS')}, OPENBLAS_NUM_THREADS={th.get('OPENBLAS_NUM_THREADS')}"
    )


def misses_explained(res: dict) -> list[str]:
    """For each missed target: by how much, and why, from this run's own figures."""
    md = []
    pp = res.get("ppo")
    if pp and not pp["targets"]["env_share"]["met"]:
        s, ts = pp["ours"]["split"], pp["ours"]["rollout_timesteps"]
        env_us = 1e6 * s["env_s"] / ts
        sb3_us = 1e6 * (s["rollout_other_s"] + s["update_s"]) / ts
        need = sb3_us / 9.0  # env / (env + sb3) < 10 %  <=>  env < sb3 / 9
        t2 = pp.get("ours_threads2", {}).get("split")
        rep, nu = pp["ours"].get("action_repeat", 10), pp["ours"].get("n_uavs", 2)
        md += [
            "### Why the env share of PPO time misses 10 %",
            "",
            f"Per SB3 timestep this run spent {env_us:.1f} µs in the env and {sb3_us:.1f} µs in SB3 itself "
            f"(policy inference, buffer, wrappers and the update of a 64x64 MLP). Below 10 % the env would "
            f"need <= {need:.1f} µs a timestep, {env_us / need:.2f}x less than now. One timestep is one UAV's "
            f"decision, and a decision is {rep} simulated steps of its env (`action_repeat = {rep}`): per env and "
            f"step, a full EIF predict and fusion (two Cholesky inversions of the 4x4 information and "
            f"covariance), {4 + 2 * nu} Gaussian draws (Box-Muller: log, sqrt, sin, cos) and {2 * nu} "
            f"arctangents; once per decision, the observations. At {1e3 * env_us * nu / rep:.0f} ns per env "
            "and step that is about 20 math-library calls plus the small matrix algebra, in scalar per-env "
            "kernels. The next factor would need the envs vectorised across SIMD lanes, or fewer simulated "
            "steps per decision, which would change the reference set-up.",
            "",
        ]
        if t2:
            x = pp["ours_threads2"]["timesteps_per_s"]["median"] / pp["ours"]["timesteps_per_s"]["median"]
            md += [
                f"With the env's step on both cores (`env_threads=2`, same run) the share is "
                f"{100 * t2['env_share']:.1f} % and PPO's throughput {x:.2f}x that with one env thread: "
                + ("the learner has no second core to spare here. " if x < 1.0 else "")
                + "The verdict is on the reference set-up (`TrainConfig` defaults, one env thread).",
                "",
            ]
    vv = res.get("vector")
    if vv and not vv["targets"]["rising"]["met"]:
        sizes = sorted(vv["results"], key=int)
        cells = []
        for b in sizes:
            r = vv["results"][b]["uavtrack"]["env_steps_per_s"]
            cells.append(f"{b}: {f0(r['median'])} ({f0(r['min'])}-{f0(r['max'])})")
        t2 = [
            vv["results"][b]["uavtrack"]["env_steps_per_s"]["median"]
            for b in sizes
            if vv["results"][b]["uavtrack"].get("threads", 1) > 1
        ]
        t2_rises = len(t2) > 1 and all(b > a for a, b in zip(t2, t2[1:]))
        md += [
            "### Why the batch curve does not keep rising",
            "",
            "Median env steps/s (range over the rounds) by num_envs: " + "; ".join(cells) + ". From 64 envs the "
            "fixed cost of a step call is already amortised and the per-env cost (the kernels above) sets the "
            "rate, so the curve is flat: where its medians differ by less than the round-to-round spread on "
            "this shared machine, their order is noise."
            + (
                " Where the default runs on several threads (from 2048 envs), the thread pool's launch "
                "cost still amortises with the batch and the curve rises to the largest size."
                if t2_rises
                else ""
            ),
            "",
        ]
    tj = vv["targets"].get("jaxmarl_ratio_4096") if vv else None
    if tj and tj["value"] is not None and not tj["met"]:
        big = max(vv["results"], key=int)
        r = vv["results"][big]
        ratio, jx = r["agent_ratio_vs_jaxmarl"], r["jaxmarl"]["env_steps_per_s"]
        ours, one = r["uavtrack"]["env_steps_per_s"], r.get("uavtrack_threads1", {}).get("env_steps_per_s")
        spread = lambda q: f"{f0(q['median'])} ({f0(q['min'])}-{f0(q['max'])})"  # noqa: E731
        md += [
            f"### Why vector_env({big}) misses 2x JaxMARL",
            "",
            f"The median per-round ratio is {ratio['median']:.2f}x ({ratio['min']:.2f}-{ratio['max']:.2f}x over the "
            f"rounds): {tj['shortfall_factor']:.2f}x short. Env steps/s, median (range over the rounds): ours "
            f"{spread(ours)} on the default threads"
            + (f", {spread(one)} on one" if one else "")
            + f"; JaxMARL's spread {spread(jx)}. Both share the 2 cores with whatever else runs, and on this "
            "host JaxMARL's figure drifts between runs more than ours, so the ratio of one run is a sample, "
            "not a constant. Where our step goes (a `perf` profile of "
            "`vector_env(4096).step` on one thread, 2026-12-25, commit d23f89c): 53 % compiled code, 43 % "
            "libm (sincos 14 %, atan2 10 %, log and log1p 10 %, sin and cos 7 %), 2 % Python. The libm calls "
            "are the model's (the Box-Muller draws, the bearings, the observation's angles and log ranges) and "
            "their bits are the replay's: a faster vector libm would move every number. What is left is SIMD "
            "across envs of the compiled part, or a cheaper observation layout (a change to the learned "
            "models' input).",
            "",
        ]
    return (
        ["## Misses: by how much, and why", "", "Profiles of the misses are in their sections above.", ""] + md
        if md
        else []
    )


def before_after(res: dict) -> list[str]:
    """This checkout against the baseline commit, timed in alternating rounds of one run."""
    ba = res.get("before_after")
    if not ba:
        return []
    md = [
        f"## {TITLES['before_after']}",
        "",
        f"`benchmarks/bench_before_after.py`: commit {ba['baseline']} (the last run of record before the work "
        f"on the misses) checked out into a temporary worktree and timed against this checkout, "
        f"{ba['rounds']} alternating rounds, each in a fresh interpreter. Medians; the change is the median "
        "of the per-round ratios after / before.",
        "",
        "| figure | before | after | after / before |",
        "|---|---|---|---|",
    ]
    for fig, f in ba["figures"].items():
        better = (f["change"]["median"] > 1) == f["higher_is_better"]
        md.append(
            f"| {fig} | {f0(f['before']['median'])} | {f0(f['after']['median'])} | "
            f"{f['change']['median']:.2f}x ({'better' if better else 'worse'}) |"
        )
    md += [
        "",
        "What changed: a decision of the World (kinematics, target truth, scans, EIF predict + fusion, "
        "reward, for all `action_repeat` steps) became one compiled numba call that runs each model's own "
        "per-env function, with compile-time matrix sizes; the models' batched numpy functions loop those same "
        "functions. Feedback guidance and the LGVF phase errors became compiled per-env laws. Large batches "
        "gain least: there numpy's per-call overhead was already amortised.",
        "",
        f"_{machine_line(ba['machine'])}_",
        "",
    ]
    return md


def ppo_scaling(res: dict) -> list[str]:
    """The batch-geometry section: throughput and training time to feedback's eval RMSE."""
    ps = res.get("ppo_scaling")
    if not ps:
        return []
    import bench_ppo_scaling as bps

    lv = ps["level"]
    lo, hi = lv["eval_seeds"]
    reward = next(iter(ps["configs"].values()))["config"].get("reward", "?")
    md = [
        f"## {TITLES['ppo_scaling']}",
        "",
        f"`benchmarks/bench_ppo_scaling.py`: the shipped general model's training config (`{ps['reference']}` "
        f"at the time of the run: N = 2, 3, 4 mixed, padded observation, partner-set extractor, reward `{reward}`, "
        "keep-out penalty) with only `num_envs`, "
        "`n_steps` and `batch_size` changed; the minibatch grows with the rollout, so every configuration takes "
        f"the same number of SGD steps per epoch. Throughput: {ps['rounds']} interleaved rounds of one rollout + "
        "update after a warm-up, median [min-max], env share = the raw env's `step_wait` / wall. Time to level: "
        f"trained from scratch (seeds {', '.join(map(str, ps['seeds']))}), evaluated after the first update past "
        f"every {ps['eval_every']:,} timesteps with the trainer's held-out evaluation ({lv['eval_scenario']}, seeds "
        f"{lo}-{hi}, overrides {lv['overrides']}), until the eval RMSE <= {lv['policy']}'s on the same seeds "
        f"({lv['feedback_pos_rmse_mean']:.2f} m"
        + (f"; target {lv['target_m']:.2f} m" if lv["target_m"] != lv["feedback_pos_rmse_mean"] else "")
        + f") or {ps['budget_s']:.0f} s of training. **Time to level is training time only (rollouts + "
        "updates); the evaluations are timed apart** (last column). Training seeds differ a lot in when they "
        "first cross the level (the model card's learning curve), so read the per-seed rows, not one.",
        "",
        *_scaling_table(ps, bps),
        f"Fastest to the level (median training seconds over the seeds): **{ps['fastest_to_level'] or 'none reached'}**.",
        "",
        f"_{machine_line(ps['machine'])}_",
        "",
    ]
    for old in ps.get("earlier", []):  # benchmarks/results/ppo_scaling_*.json
        cfg = next(iter(old["configs"].values()))["config"]
        md += [
            f"### Earlier run: reward `{cfg.get('reward', '?')}`, overrides {cfg.get('overrides')}, seeds "
            f"{', '.join(map(str, old['seeds']))}, {old['budget_s']:.0f} s per configuration, level "
            f"{old['level']['target_m']:.2f} m",
            "",
            *_scaling_table(old, bps),
            f"_{machine_line(old['machine'])}_",
            "",
        ]
    return md


def _scaling_table(run: dict, bps) -> list[str]:
    """One batch-geometry run's table (``bench_ppo_scaling``'s columns), then a blank line."""
    return [
        "| " + " | ".join(bps.HEADERS) + " |",
        "|" + "---|" * len(bps.HEADERS),
        *("| " + " | ".join(row) + " |" for row in bps.table_rows(run)),
        "",
    ]


def summary_rows_more(res: dict) -> list[str]:
    """The summary table's rows for figures 7-9 (where their JSON exists)."""
    md = []
    tr = res.get("torchrl")
    if tr and tr.get("results"):
        cells = [
            f"B={b}: {tr['results'][b]['ratio_vs_vmas']['median']:.2f}x"
            for b in sorted(tr["results"], key=int)
            if "ratio_vs_vmas" in tr["results"][b]
        ]
        big = str(max(int(b) for b in tr["results"]))
        md.append(
            f"| 7. torchrl_env({big}) {tr['scenario']} | "
            f"{f0(tr['results'][big]['uavtrack']['agent_steps_per_s'])} agent steps/s | "
            f"VMAS {tr['vmas_scenario']} TorchRL env (N={tr['n_agents']}) | {', '.join(cells) or '-'} | - | - |"
        )
    co = res.get("cost")
    if co and co.get("results"):
        worst = max(co["results"].values(), key=lambda r: (r["n_envs"], r["n_uavs"]))
        md.append(
            f"| 8. kernel µs per env-step, B={worst['n_envs']} N={worst['n_uavs']} | "
            f"{worst['kernel']['us_per_env_step']:.2f} µs | floor {worst['floor']['us_per_env_step']:.2f} µs | "
            f"{worst['kernel_over_floor']['median']:.2f}x the floor | - | - |"
        )
    su = res.get("suite")
    if su:
        t = su["targets"].get("wall")
        md.append(
            f"| 9. `{su['command']}` | {su['wall_s']:.0f} s ({su['wall_s'] / 60:.1f} min, {su['how']}) | | | "
            f"<= 900 s | {verdict(t) if t else '-'} |"
        )
    else:
        md.append(
            "| 9. the leaderboard suite, 200 episodes | not in this run (`benchmarks/bench_suite.py`) | | | "
            "<= 900 s | - |"
        )
    return md


def torchrl_section(tr: dict | None) -> list[str]:
    """Figure 7: our batched TorchRL env against VMAS's own TorchRL env, same run."""
    if not tr:
        return []
    md = [
        f"## {TITLES['torchrl']}",
        "",
        f"`uavtrack_env.torchrl_env(B, '{tr['scenario']}')` (N = {tr['n_agents']} UAVs in one group, its "
        "default `infos=True`, auto-reset at the horizon) vs `torchrl.envs.libs.vmas.VmasEnv("
        f"'{tr['vmas_scenario']}', num_envs=B, n_agents={tr['n_agents']}, device='cpu')`, both driven by "
        "`env.step_and_maybe_reset(td)` as a TorchRL collector does, random actions drawn before the clock, "
        f"torch threads 1, {tr['rounds']} alternating rounds; medians, ratio = median of the per-round ratios.",
        "",
        "| B | uavtrack env/s | uavtrack agent/s | VMAS env/s | VMAS agent/s | x VMAS [min-max] |",
        "|---|---|---|---|---|---|",
    ]
    for b in sorted(tr["results"], key=int):
        r = tr["results"][b]
        cells = [b, f0(r["uavtrack"]["env_steps_per_s"]["median"]), f0(r["uavtrack"]["agent_steps_per_s"])]
        if "vmas" in r:
            q = r["ratio_vs_vmas"]
            cells += [
                f0(r["vmas"]["env_steps_per_s"]["median"]),
                f0(r["vmas"]["agent_steps_per_s"]),
                f"{q['median']:.2f} [{q['min']:.2f}-{q['max']:.2f}]",
            ]
        else:
            cells += ["-"] * 3
        md.append("| " + " | ".join(str(c) for c in cells) + " |")
    md.append("")
    md += [f"- **{k}**: {note}" for k, note in tr.get("notes", {}).items()]
    return md + ["", f"_{machine_line(tr['machine'])}_", ""]


def cost_section(co: dict | None) -> list[str]:
    """Table 8: µs per env-step of the kernel and of vector_env, beside the floor."""
    if not co:
        return []
    md = [
        f"## {TITLES['cost']}",
        "",
        "µs per env-step on one thread (`benchmarks/bench_cost.py`): **kernel** = `World.act` (its action check and "
        "the compiled step); "
        "**vector_env** = `vector_env(B, threads=1).step` (checks, kernel, observations, infos); **floor** = a "
        "compiled loop of only what no implementation can skip per env-step: two 4x4 SPD inverses (the EIF's "
        "predict and fusion), 2N Gaussian draws and N `atan2`, through the kernel's own routines. "
        f"{co['rounds']} alternating rounds, medians.",
        "",
        "| N | B | floor µs | kernel µs | vector_env µs | kernel / floor | vector_env / kernel |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in co["results"].values():
        md.append(
            f"| {r['n_uavs']} | {r['n_envs']} | {r['floor']['us_per_env_step']:.2f} | "
            f"{r['kernel']['us_per_env_step']:.2f} | {r['vector_env']['us_per_env_step']:.2f} | "
            f"{r['kernel_over_floor']['median']:.2f} | {r['vector_over_kernel']['median']:.2f} |"
        )
    return md + ["", f"_{machine_line(co['machine'])}_", ""]


def suite_section(su: dict | None) -> list[str]:
    """Section 9: the suite's wall time, from results/suite.json (timed or recorded)."""
    md = [f"## {TITLES['suite']}", ""]
    if not su:
        return md + [
            "Not measured in this run: `make bench` leaves out the ~20 min suite. Time it on a quiet machine "
            "with `python benchmarks/bench_suite.py` (or record a wall time measured elsewhere with "
            "`--record SECONDS --note ...`), then `python benchmarks/make_results.py --render-only`.",
            "",
        ]
    t = su["targets"].get("wall")
    note = f" ({su['note']})" if su.get("note") else ""
    return md + [
        f"`{su['command']}`: **{su['wall_s']:.0f} s ({su['wall_s'] / 60:.1f} min)**, exit {su['returncode']}, "
        f"{su['how']}{note}; target <= 15 min: "
        f"{verdict(t) if t else '- (not the 200-episode suite)'}.",
        "",
        f"_{machine_line(su['machine'])}_",
        "",
    ]


def network_section(nw: dict | None) -> list[str]:
    """Section 10: the batched step on a perfect and on lossy networks, from results/network.json."""
    md = [f"## {TITLES['network']}", ""]
    if not nw:
        return md + ["Not measured in this run: `python benchmarks/bench_network.py` (~2 min).", ""]
    md += [
        f"`World({nw['scenario']!r})`, {nw['num_envs']} envs, N = {nw['n_agents']}, one thread, random actions "
        f"sampled before the clock, {nw['steps_per_round']} steps a round, cases in alternating rounds. A lossy "
        "network gives each UAV its own filter (docs/model.md §8): N filters, each fusing up to N scans, beside "
        "the fused one the reward reads.",
        "",
        "| case | agent steps/s (median) | step time x the perfect network's | goal |",
        "|---|---|---|---|",
    ]
    for name, c in nw["cases"].items():
        t = nw["targets"].get(name)
        goal = f"<= {t['goal']:g}x: {verdict(t)}" if t else "(reference)"
        md.append(
            f"| {name} | {f0(c['agent_steps_per_s']['median'])} | {c['cost_x_perfect']['median']:.2f}x | {goal} |"
        )
    md += [
        "",
        "Why a lossy step costs this much: each UAV's filter step (predict and track-managed update) costs "
        "about what the fused filter's does, a large share of the whole perfect step, so N exact local filters "
        "cost about 1 + N x that share; a delay of d re-runs d + 1 filter steps per UAV. The breakdown and "
        "the route to the 2x goal: docs/model.md §8.5.",
    ]
    return md + ["", f"_{machine_line(nw['machine'])}_", ""]


def render(res: dict, walls: dict, quick: bool) -> str:
    any_m = next((r["machine"] for r in res.values() if r and "machine" in r), {})
    v = dict(any_m.get("versions", {}))
    for r in res.values():  # the JaxMARL versions come from its own interpreter
        for k in ("jax", "jaxmarl"):
            if r and r.get("machine", {}).get("versions", {}).get(k):
                v[k] = r["machine"]["versions"][k]
    md = ["# Benchmarks", ""]
    if quick:
        md += ["> **Quick smoke run** (`--quick`): short rounds, not the figures of record.", ""]
    md += [
        f"Generated by `make bench` (`python benchmarks/make_results.py{' --quick' if quick else ''}`) on "
        f"{any_m.get('time_utc', '?')}; regenerate it with the same command. Every ratio compares figures "
        "measured in the **same run**, in alternating rounds (ours, peer, peer, ours, ...) after a warm-up; "
        "figures are medians over the rounds and a ratio is the median of the per-round ratios.",
        "",
        f"- code: commit {any_m.get('git', {}).get('commit')}"
        + (
            " plus uncommitted changes to " + ", ".join(f"`{x}`" for x in any_m["git"]["modified"])
            if any_m.get("git", {}).get("dirty")
            else ""
        )
        + " (untracked files not listed)",
        f"- machine: {any_m.get('cpu_model')}, {any_m.get('cpu_count')} cores, Python {any_m.get('python')}, "
        f"{any_m.get('platform')}",
        "- versions: " + ", ".join(f"{k} {val}" for k, val in v.items() if val),
        f"- numpy BLAS: {any_m.get('threads', {}).get('numpy_blas')}",
        "- load average (1, 5, 15 min) at the start and end of each benchmark is listed with it: other "
        "processes share these 2 cores, which is why every comparison is made within one run.",
        "",
    ]
    # summary
    md += [
        "## Summary",
        "",
        "| figure | uavtrack | peer (same run) | ratio | target | result |",
        "|---|---|---|---|---|---|",
    ]
    p = res.get("parallel")
    if p:
        peer = p.get("peer", {})
        pr = peer.get("env_steps_per_s", {}).get("median")
        md.append(
            f"| 1. step rate, parallel_env paper-4uav (N=4) | {f0(p['ours']['env_steps_per_s']['median'])} "
            f"env steps/s | MPE2 simple_spread: {f0(pr) if pr else peer.get('skipped', '-')} | "
            f"{p['ratio']['median']:.2f}x | >= 5,000 steps/s | {verdict(p['targets'].get('rate'))} |"
            if "ratio" in p
            else f"| 1. step rate | {f0(p['ours']['env_steps_per_s']['median'])} env steps/s | {peer.get('skipped')} "
            f"| - | >= 5,000 steps/s | {verdict(p['targets'].get('rate'))} |"
        )
        if "ratio" in p["targets"]:
            md.append(
                f"| 1. step rate vs MPE2 | | | {p['ratio']['median']:.2f}x | >= 3.5x MPE2 | "
                f"{verdict(p['targets']['ratio'])} |"
            )
    vv = res.get("vector")
    if vv:
        big = str(max(int(b) for b in vv["results"]))
        r = vv["results"][big]
        peers = []
        if "vmas" in r:
            peers.append(f"VMAS navigation (N=4): {f0(r['vmas']['agent_steps_per_s'])}")
        if "jaxmarl" in r:
            peers.append(f"JaxMARL MPE spread (N=3): {f0(r['jaxmarl']['agent_steps_per_s'])}")
        ratio = (f"{r['ratio_vs_vmas']['median']:.2f}x VMAS" if "ratio_vs_vmas" in r else "-") + (
            f", {r['agent_ratio_vs_jaxmarl']['median']:.2f}x JaxMARL" if "agent_ratio_vs_jaxmarl" in r else ""
        )
        md.append(
            f"| 2. batched, vector_env({big}) paper-4uav | {f0(r['uavtrack']['agent_steps_per_s'])} agent steps/s | "
            f"{'; '.join(peers) or '-'} | {ratio} | >= 1,000,000 agent steps/s | "
            f"{verdict(vv['targets'].get('agent_steps_4096'))} |"
        )
        md.append(
            f"| 2. batch curve rises to {big} | {' → '.join(f0(x) for x in vv['targets']['rising']['curve_env_steps_per_s'])} "
            f"env steps/s | | | rising | {'**met**' if vv['targets']['rising']['met'] else '**missed**'} |"
        )
        tj = vv["targets"].get("jaxmarl_ratio_4096")
        if tj:
            one = r.get("agent_ratio_vs_jaxmarl_1thread")
            one = f"; {one['median']:.2f}x on 1 thread" if one else ""
            md.append(
                f"| 2. vector_env({big}) vs JaxMARL, agent steps/s | {tj['value']:.2f}x "
                f"(default threads){one} | "
                f"JaxMARL MPE spread | {tj['value']:.2f}x | >= 2x | {verdict(tj)} |"
            )
    pp = res.get("ppo")
    if pp:
        peer = pp.get("peer", {})
        pr = peer.get("timesteps_per_s", {}).get("median")
        md.append(
            f"| 3. SB3 PPO timesteps/s | {f0(pp['ours']['timesteps_per_s']['median'])} | "
            f"MPE2 simple_spread: {f0(pr) if pr else '-'} | "
            f"{pp['ratio']['median']:.2f}x | >= 1.5x MPE2 | {verdict(pp['targets'].get('ratio'))} |"
            if "ratio" in pp
            else f"| 3. SB3 PPO timesteps/s | {f0(pp['ours']['timesteps_per_s']['median'])} | - | - | "
            f">= 1.5x MPE2 | - |"
        )
        es = pp["ours"]["split"]["env_share"]
        pes = peer.get("split", {}).get("env_share")
        md.append(
            f"| 3. env share of PPO wall time | {100 * es:.1f} % | "
            f"{'MPE2: %.1f %%' % (100 * pes) if pes is not None else '-'} | | < 10 % | "
            f"{verdict(pp['targets'].get('env_share'))} |"
        )
    lt = res.get("latency")
    if lt:
        for label, t in lt.get("targets", {}).items():
            goal = f"<= {t['goal']:,.0f} µs"
            md.append(f"| 4. latency {label} | {t['value']:,.1f} µs | | | {goal} | {verdict(t)} |")
    rp = res.get("reproduce")
    if rp:
        if rp.get("status") == "not available":
            md.append("| 5. `python -m baselines.reproduce` | not available | | | <= 600 s | - |")
        else:
            t = rp["targets"].get("wall")
            md.append(
                f"| 5. `{rp['command']}` | {rp['wall_s']:.0f} s ({rp['status']}) | | | <= 600 s | "
                f"{verdict(t) if t else rp.get('target_note', '-')} |"
            )
    md += summary_rows_more(res)
    md.append("")
    # sections
    if p:
        md += [
            f"## {TITLES['parallel']}",
            "",
            f"`{p['ours']['env']}` (N = 4, action_repeat = {p['ours']['action_repeat']}: a full EIF predict + "
            f"fusion of all 4 scans every step) vs `{p.get('peer', {}).get('env', '-')}`, random actions sampled "
            f"before the clock, no render, resets counted; {p['rounds']} rounds x {p['steps_per_round']} steps.",
            "",
            "| env | env steps/s (median) | min | max |",
            "|---|---|---|---|",
            f"| uavtrack paper-4uav | {f0(p['ours']['env_steps_per_s']['median'])} | "
            f"{f0(p['ours']['env_steps_per_s']['min'])} | {f0(p['ours']['env_steps_per_s']['max'])} |",
        ]
        if "env_steps_per_s" in p.get("peer", {}):
            q = p["peer"]["env_steps_per_s"]
            md.append(f"| MPE2 simple_spread_v3 (N=3) | {f0(q['median'])} | {f0(q['min'])} | {f0(q['max'])} |")
            md += [
                "",
                f"Ratio {p['ratio']['median']:.2f}x (per-round range {p['ratio']['min']:.2f}-{p['ratio']['max']:.2f}). "
                f"Target >= 5,000 env steps/s: {verdict(p['targets']['rate'])}; >= 3.5x MPE2: "
                f"{verdict(p['targets']['ratio'])}.",
            ]
        md += ["", f"_{machine_line(p['machine'])}_", ""]
        md += hot_spots(p.get("profile"), title="parallel_env('paper-4uav').step")
    if vv:
        md += [
            f"## {TITLES['vector']}",
            "",
            "`vector_env(B, 'paper-4uav')` (N = 4, SB3 VecEnv, auto-reset at the horizon) vs VMAS `navigation` "
            "(CPU, n_agents = 4, torch threads as below, no resets in the loop) and JaxMARL MPE simple_spread_v3 "
            "(3 agents, continuous, `jax.vmap` + `lax.scan`, jit, auto-reset every 25 steps). Env steps/s are "
            "medians; agent steps/s = env steps/s x agents.",
            "",
        ]
        hdr = (
            "| num_envs | uavtrack env/s | uavtrack agent/s | VMAS env/s | VMAS agent/s | x VMAS | JaxMARL env/s | "
            "JaxMARL agent/s | x JaxMARL (agent) | uavtrack, 1 thread: env/s (x JaxMARL) |"
        )
        md += [hdr, "|---" * 10 + "|"]
        for b in sorted(vv["results"], key=int):
            r = vv["results"][b]
            cells = [b, f0(r["uavtrack"]["env_steps_per_s"]["median"]), f0(r["uavtrack"]["agent_steps_per_s"])]
            if "vmas" in r:
                cells += [
                    f0(r["vmas"]["env_steps_per_s"]["median"]),
                    f0(r["vmas"]["agent_steps_per_s"]),
                    f"{r['ratio_vs_vmas']['median']:.2f}",
                ]
            else:
                cells += ["-"] * 3
            if "jaxmarl" in r:
                cells += [
                    f0(r["jaxmarl"]["env_steps_per_s"]["median"]),
                    f0(r["jaxmarl"]["agent_steps_per_s"]),
                    f"{r['agent_ratio_vs_jaxmarl']['median']:.2f}",
                ]
            else:
                cells += ["-"] * 3
            t1 = r.get("uavtrack_threads1")
            ratio1 = r.get("agent_ratio_vs_jaxmarl_1thread")
            cells.append(
                f"{f0(t1['env_steps_per_s']['median'])}" + (f" ({ratio1['median']:.2f}x)" if ratio1 else "")
                if t1
                else "-"
            )
            md.append("| " + " | ".join(str(c) for c in cells) + " |")
        md += [
            "",
            "The uavtrack columns are `vector_env(B)` as a user gets it: its default thread count (one thread "
            "per 1024 envs, at most the cores: `world.auto_threads`), the same numbers bit for bit for any "
            "count; the last column is `threads=1` where the default uses more (VMAS runs with torch threads 1).",
            "",
        ]
        for k, note in vv.get("notes", {}).items():
            md.append(f"- **{k}**: {note}")
        jw = vv["machine"].get("jaxmarl_worker")
        if jw:
            py = jw["python"]
            if py.startswith(str(common.ROOT) + "/"):
                py = py[len(str(common.ROOT)) + 1 :]
            md.append(
                f"- JaxMARL ran in its own interpreter (`{py}`, found by {jw['found_by']}; "
                f"jax {jw.get('jax')}, devices {jw.get('devices')})."
            )
        t = vv["targets"].get("agent_steps_4096")
        if t:
            md.append(
                f"- Target >= 1,000,000 agent steps/s at 4096 envs: {verdict(t)}; curve rising to the largest "
                f"num_envs: {'**met**' if vv['targets']['rising']['met'] else '**missed**'}."
            )
        md += ["", f"_{machine_line(vv['machine'])}_", ""]
        md += hot_spots(vv.get("profile"), title=f"vector_env({vv.get('profile', {}).get('num_envs', '')}).step")
    if pp:
        hp = pp["hyperparameters"]
        md += [
            f"## {TITLES['ppo']}",
            "",
            f"SB3 PPO, the reference model's hyperparameters (`training.config.TrainConfig` defaults: "
            f"{hp['num_envs']} envs, n_steps {hp['n_steps']}, batch {hp['batch_size']}, {hp['n_epochs']} epochs, "
            f"net {hp['net_arch']}, reward-only VecNormalize), torch threads 1. Ours: `{pp['ours']['env']}` "
            f"({pp['ours']['slots']} slots, {pp['ours']['rollout_timesteps']} timesteps a rollout; one SB3 timestep "
            f"is one UAV decision = 10 simulation steps). Peer: {pp.get('peer', {}).get('env', '-')} "
            f"({pp.get('peer', {}).get('slots', '-')} slots). One round = one rollout + its updates; "
            f"{pp['rounds']} rounds after a warm-up. Split (median seconds per round): `step_wait` of the raw "
            "VecEnv (a timing VecEnvWrapper), the rest of the rollout (policy inference, buffer, VecMonitor/"
            "VecNormalize), and the PPO update.",
            "",
            "| learner | timesteps/s | env (step_wait) s | rollout other s | update s | env share |",
            "|---|---|---|---|---|---|",
        ]
        for key, lab in (
            ("ours", "uavtrack"),
            ("ours_threads2", "uavtrack, env_threads=2 (not the reference)"),
            ("peer", "MPE2 simple_spread"),
        ):
            if key in pp and "split" in pp[key]:
                s = pp[key]["split"]
                md.append(
                    f"| {lab} | {f0(pp[key]['timesteps_per_s']['median'])} | {s['env_s']:.3f} | "
                    f"{s['rollout_other_s']:.3f} | {s['update_s']:.3f} | {100 * s['env_share']:.1f} % |"
                )
        md.append("")
        if "ratio" in pp:
            md.append(
                f"Ratio {pp['ratio']['median']:.2f}x (per-round range {pp['ratio']['min']:.2f}-"
                f"{pp['ratio']['max']:.2f}); target >= 1.5x: {verdict(pp['targets']['ratio'])}. Env share "
                f"target < 10 %: {verdict(pp['targets']['env_share'])}."
            )
        md += ["", f"_{machine_line(pp['machine'])}_", ""]
        md += hot_spots(pp.get("profile"), title="one uavtrack PPO round (rollout + update)")
    if lt:
        md += [
            f"## {TITLES['latency']}",
            "",
            "`baselines.make_policy(name, env)` and `policy.act_batch(team)` on the team picture "
            "`env.world.team()` (B = 1), timed alone, along closed-loop episodes (the env is stepped with the "
            f"policy's actions); held decisions (PPO's 10-step interval) are not counted. "
            f"{lt['episodes']} episode(s) per policy; the figure is the median of the per-episode medians.",
            "",
            "| policy | scenario | decisions | median µs | per-episode range µs | p90 µs | target |",
            "|---|---|---|---|---|---|---|",
        ]
        for label, r in lt["results"].items():
            if "skipped" in r:
                md.append(f"| {label} | | | {r['skipped']} | | | |")
                continue
            t = r.get("target")
            pe = r["per_episode_median_us"]
            tgt = f"<= {t['goal']:,.0f}: {verdict(t)}" if t else "-"
            md.append(
                f"| {label} | {r['scenario']} | {r['decisions']} | {r['median_us']:,.1f} | "
                f"{min(pe):,.1f}-{max(pe):,.1f} | {r['p90_us']:,.1f} | {tgt} |"
            )
        md += ["", f"_{machine_line(lt['machine'])}_", ""]
        for label, prof in lt.get("profiles", {}).items():
            md += hot_spots(prof, title=f"{label} act_batch ({prof.get('replayed_decisions')} replayed decisions)")
    if rp:
        md += [f"## {TITLES['reproduce']}", ""]
        if rp.get("status") == "not available":
            md += ["Not available: `baselines.reproduce` does not exist in this checkout.", ""]
        else:
            md += [
                f"`{rp['command']}` run end to end in a subprocess (into a scratch folder), "
                f"{rp.get('episodes')} trials per policy and scenario: **{rp['wall_s']:.1f} s "
                f"({rp['wall_s'] / 60:.1f} min)**, {rp['status']}"
                + (
                    f"; the reproduction's own clock (experiments only): {rp['reported_wall_s']:.1f} s"
                    if rp.get("reported_wall_s")
                    else ""
                )
                + ".",
                "",
            ]
            t = rp["targets"].get("wall")
            md.append(
                f"Target <= 600 s on 2 cores: {verdict(t) if t else rp.get('target_note', '-')}"
                + (f" ({t['note']})" if t and t.get("note") else "")
                + "."
            )
            md += ["", f"_{machine_line(rp['machine'])}; load after the run {rp.get('loadavg_after_run')}_", ""]
            bd = rp.get("breakdown")
            if bd:
                md += [
                    f"Where the time goes ({bd['note']}):",
                    "",
                    "| policy | scenario | batch s | share |",
                    "|---|---|---|---|",
                ]
                md += [
                    f"| {r['policy']} | {r['scenario']} | {r['batch_s']:.1f} | {100 * r['share']:.1f} % |"
                    for r in bd["rows"]
                ]
                md.append("")
            md += hot_spots(rp.get("profile"), title=rp.get("profile", {}).get("what", ""))
    md += ppo_scaling(res)
    md += torchrl_section(res.get("torchrl"))
    md += cost_section(res.get("cost"))
    md += suite_section(res.get("suite"))
    md += network_section(res.get("network"))
    md += misses_explained(res)
    md += before_after(res)
    if walls:
        md += ["## Benchmark wall times", "", "| script | wall s | exit |", "|---|---|---|"]
        md += [
            f"| bench_{n}.py | {w['wall_s']:.0f} | {w['returncode']} |"
            if not w.get("skipped")
            else f"| bench_{n}.py | - | skipped: {w['skipped']} |"
            for n, w in walls.items()
        ]
        md.append("")
    md += ["Raw figures (every round, machine info, thread settings, versions) are in `benchmarks/results/*.json`.", ""]
    return "\n".join(md)


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="smoke run; writes benchmarks/results/quick/ (RESULTS.md and the JSON)"
    )
    ap.add_argument("--only", nargs="+", choices=BENCHES + OPTIONAL, default=None)
    ap.add_argument("--skip", nargs="+", choices=BENCHES, default=[])
    ap.add_argument("--render-only", action="store_true", help="only render the markdown from the JSON files")
    ap.add_argument("--jax-python", default=None, help="interpreter with jaxmarl (bench_vector.py --jax-python)")
    ap.add_argument(
        "--reproduce-episodes",
        type=int,
        default=None,
        help="trials for bench_reproduce.py (default: the reproduction's own 200)",
    )
    args = ap.parse_args(argv)
    names = [n for n in (args.only or BENCHES) if n not in args.skip]
    extra = {
        "vector": ["--jax-python", args.jax_python] if args.jax_python else [],
        "reproduce": ["--episodes", str(args.reproduce_episodes)] if args.reproduce_episodes else [],
    }
    walls_path = (common.QUICK_RESULTS if args.quick else common.RESULTS) / "walls.json"
    walls = {}
    if not args.render_only:
        t0 = time.perf_counter()
        walls = run_all(names, args.quick, extra)
        print(f"\nall benchmarks: {time.perf_counter() - t0:.0f} s")
        old = json.loads(walls_path.read_text()) if walls_path.exists() else {}
        walls = {**old, **walls}
        walls_path.parent.mkdir(parents=True, exist_ok=True)
        walls_path.write_text(json.dumps(walls, indent=1))
    elif walls_path.exists():
        walls = json.loads(walls_path.read_text())
    res = {}
    rdir = common.QUICK_RESULTS if args.quick else common.RESULTS
    for n in BENCHES + OPTIONAL:
        f = rdir / f"{n}.json"
        res[n] = json.loads(f.read_text()) if f.exists() else None
    if res.get("ppo_scaling"):  # runs of earlier reference configs, rendered below the current one
        res["ppo_scaling"]["earlier"] = [json.loads(f.read_text()) for f in sorted(rdir.glob("ppo_scaling_*.json"))]
    out = common.QUICK_RESULTS / "RESULTS.md" if args.quick else common.HERE / "RESULTS.md"
    out.write_text(render(res, walls, args.quick))
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    main()
