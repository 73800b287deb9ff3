"""The leaderboard end to end: files, tables, seeds, rules, bad input, interruption, the README's commands."""

from __future__ import annotations

import csv
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from tiny import skip_without_training_stack

from baselines import backends, leaderboard, outputs, specs, tasks
from baselines.evaluation import EpisodeSpec

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "baselines" / "models" / "ppo_paper-2uav.zip"
POLICIES = [
    "feedback",
    "lgvf",
    "pursuit",
    "offset_pursuit",
    "random",
    "rho",
    "ppo:ppo_paper-2uav",
    "ppo:ppo_general",
]  # + the shipped models
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _cli(*args, timeout=600):
    cmd = [sys.executable, "-m", "baselines.leaderboard", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, env=ENV)


def _run(out, *extra):
    return _cli("--quick", "--episodes", "3", "--set", "horizon=120", "--out", str(out), "--no-progress", *extra)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("lb")
    r = _run(out, "--workers", "2", "--replay", "feedback")
    assert r.returncode == 0, r.stderr
    return out, r


def _strict(path):
    def no_constant(name):
        raise AssertionError(f"{path} holds the non-JSON token {name}")

    return json.loads(Path(path).read_text(), parse_constant=no_constant)


def test_quick_leaderboard_writes_everything(quick):
    skip_without_training_stack()  # the quick board flies the shipped ppo: model
    out, r = quick
    md = (out / "leaderboard.md").read_text()
    for p in POLICIES:
        assert f"| {p} |" in md, p
        assert f"| {p} |" in r.stdout, p
    assert "## approach-2" in md and "95 % CI" in md and "Δ vs feedback" in md
    rows = list(csv.DictReader(open(out / "leaderboard.csv")))
    assert {row["policy"] for row in rows} == set(POLICIES)
    assert all(float(row["headline_lo"]) <= float(row["headline_mean"]) <= float(row["headline_hi"]) for row in rows)
    rec = _strict(out / "leaderboard.json")
    assert rec["version"] and rec["config"]["episodes"] == 3 and rec["partial"] is False
    assert rec["scenarios"]["approach-2"]["horizon"] == 120
    assert rec["scenarios"]["approach-2"]["standoff"] == tasks.STANDOFF
    eps = rec["episodes"]["approach-2"]["feedback"]
    assert [e["seed"] for e in eps] == [200_000, 200_001, 200_002]  # held-out seeds by default
    head = rec["summary"]["approach-2"]["feedback"]
    assert head["headline_mean"] == pytest.approx(np.mean([e["headline"] for e in eps]))
    for f in ("trajectories", "separations", "errors", "distribution"):
        assert (out / "figures" / f"approach-2_{f}.png").stat().st_size > 10_000
    assert (out / "replays" / "approach-2_feedback.gif").stat().st_size > 5_000
    assert "replays/approach-2_feedback.gif" in md
    assert (out / ".lock").read_text() == ""  # released
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]
    umask = os.umask(0)
    os.umask(umask)
    for f in ("leaderboard.md", "leaderboard.json", "figures/approach-2_errors.png", "replays/approach-2_feedback.gif"):
        assert (out / f).stat().st_mode & 0o777 == 0o666 & ~umask, f  # atomic writes keep the usual mode


def _check(schema, value):
    """Validate against the schema with jsonschema (an independent implementation of the standard)."""
    import jsonschema

    jsonschema.validators.validator_for(schema).check_schema(schema)
    jsonschema.validate(value, schema)


def test_json_matches_its_schema(quick):
    import jsonschema

    schema = json.loads((ROOT / "docs" / "leaderboard.schema.json").read_text())
    rec = _strict(quick[0] / "leaderboard.json")
    _check(schema, rec)
    broken = json.loads(json.dumps(rec))
    broken["summary"]["approach-2"]["feedback"]["violations"] = "none"
    with pytest.raises(jsonschema.ValidationError, match="none"):
        _check(schema, broken)
    del broken["episodes"]["approach-2"]["lgvf"][0]["min_range_m"]
    broken["summary"]["approach-2"]["feedback"]["violations"] = 0
    with pytest.raises(jsonschema.ValidationError, match="min_range_m"):
        _check(schema, broken)


def _numbers(rec):
    keep = {}
    for sc, rows in rec["summary"].items():
        for p, row in rows.items():
            keep[(sc, p)] = {k: v for k, v in row.items() if k != "latency_us"}
    return keep, rec["episodes"]


def test_same_command_same_numbers(quick, tmp_path):
    out, _ = quick
    r = _run(tmp_path, "--workers", "1", "--backend", "serial")
    assert r.returncode == 0, r.stderr
    assert _numbers(_strict(out / "leaderboard.json")) == _numbers(_strict(tmp_path / "leaderboard.json"))


def test_chunks_do_not_depend_on_workers():
    spec = EpisodeSpec("random", "paper-2uav", overrides={"horizon": 20})
    seeds = list(range(30))
    tasks_ = [(spec, c, False) for c in backends.chunks(seeds, 7)]
    serial = backends.run_tasks(tasks_, backend="serial")
    pooled = backends.run_tasks(tasks_, backend="process", workers=2)
    for s, p in zip(serial, pooled):
        assert s["seeds"] == p["seeds"]
        for k in s["series"]:
            np.testing.assert_array_equal(s["series"][k], p["series"][k])


# -- policy specs ---------------------------------------------------------------------------------
def test_policy_parameters_and_labels(tmp_path):
    skip_without_training_stack()  # ppo: labels
    assert specs.split_params("feedback[k=[2.0,2.0],handover=false]") == (
        "feedback",
        {"k": [2.0, 2.0], "handover": False},
    )
    assert specs.split_params("mypkg.mod:MyPolicy") == ("mypkg.mod:MyPolicy", {})
    assert specs.split_params("ppo:runs/a/best.zip[deterministic=false]") == (
        "ppo:runs/a/best.zip",
        {"deterministic": False},
    )
    for bad in ("feedback[k]", "feedback[k=1", "[k=1]"):
        with pytest.raises(ValueError, match="parameter|name\\[key=value|policy name"):
            specs.split_params(bad)
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
        shutil.copy(SHIPPED, tmp_path / d / "m.zip")
        shutil.copy(SHIPPED.with_suffix(".json"), tmp_path / d / "m.json")
    given = [f"ppo:{tmp_path / 'a' / 'm.zip'}", f"ppo:{tmp_path / 'b' / 'm.zip'}", "lgvf", "lgvf[v_d=80.0]"]
    labels = specs.unique_labels(given)
    assert list(labels.values()) == ["ppo:a/m", "ppo:b/m", "lgvf", "lgvf[v_d=80.0]"]
    out = tmp_path / "out"
    rows = leaderboard.main(
        [
            "--scenarios",
            "paper-2uav",
            "--policies",
            *given,
            "--episodes",
            "2",
            "--set",
            "horizon=40",
            "--out",
            str(out),
            "--no-progress",
            "--backend",
            "serial",
            "--no-figures",
        ]
    )["paper-2uav"]
    assert set(rows) == set(labels.values())  # both models kept, both LGVF variants kept
    assert rows["ppo:a/m"]["headline_mean"] == rows["ppo:b/m"]["headline_mean"]  # same weights
    assert rows["lgvf"]["headline_mean"] != rows["lgvf[v_d=80.0]"]["headline_mean"]


# -- bad input fails early ------------------------------------------------------------------------
def test_bad_arguments_fail_clearly(tmp_path):
    with pytest.raises(ValueError, match="unknown scenario"):
        leaderboard.main(["--scenarios", "paper-9uav", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="did you mean.*sigma_r"):
        leaderboard.main(["--set", "sigma_rr=3", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="unknown policy"):
        leaderboard.main(
            [
                "--policies",
                "nosuch",
                "--episodes",
                "1",
                "--set",
                "horizon=5",
                "--out",
                str(tmp_path),
                "--workers",
                "1",
                "--no-progress",
            ]
        )
    with pytest.raises(ValueError, match="unknown task"):
        leaderboard.main(["--task", "approach-9", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="held-out evaluation range"):
        leaderboard.main(["--task", "approach-2", "--seed", "0", "--out", str(tmp_path)])
    assert not (tmp_path / "leaderboard.md").exists()


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--episodes", "0"], "--episodes must be an integer >= 1, got 0"),
        (["--episodes", "-3"], "--episodes must be an integer >= 1, got -3"),
        (["--episodes", "ten"], "--episodes must be an integer >= 1, got 'ten'"),
        (["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        (["--workers", "0"], "--workers must be an integer >= 1, got 0"),
    ],
)
def test_cli_numbers_are_validated(args, msg, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        leaderboard.main([*args, "--out", str(tmp_path)])
    assert e.value.code == 2 and msg in capsys.readouterr().err


def test_set_values_are_checked_for_every_task_before_any_work(monkeypatch, tmp_path):
    def no_work(*a, **k):
        raise AssertionError("work started before --set was validated")

    monkeypatch.setattr(leaderboard, "run_units", no_work)
    with pytest.raises(ValueError, match="sigma_r=-1"):
        leaderboard.main(["--suite", "--set", "sigma_r=-1", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="standoff"):
        leaderboard.main(["--task", "approach-2", "--set", "standoff=-5", "--out", str(tmp_path)])


def test_the_command_line_turns_bad_input_into_a_usage_error(tmp_path):
    skip_without_training_stack()  # the refusal is ppo:'s
    r = _cli("--task", "approach-2", "--policies", "feedback", "ppo:no_such_model", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "no_such_model" in r.stderr and "shipped models, by name: ppo_general, ppo_paper-2uav" in r.stderr
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_shipped_models_are_found_by_name(tmp_path, monkeypatch):
    skip_without_training_stack()
    from baselines.model_zip import SHIPPED_MODELS, model_config, resolve_model

    assert resolve_model("ppo_general") == SHIPPED_MODELS / "ppo_general.zip"
    assert resolve_model("ppo_general.zip") == SHIPPED_MODELS / "ppo_general.zip"
    assert model_config("ppo_general")["max_partners"] == 5  # the card: the seed check reads it
    monkeypatch.chdir(tmp_path)
    (tmp_path / "ppo_general.zip").write_bytes(b"mine")
    assert resolve_model("ppo_general") == Path("ppo_general.zip")  # a local file wins
    assert resolve_model("elsewhere/ppo_general") == Path("elsewhere/ppo_general")  # a path is not a name


def test_a_named_policy_that_cannot_run_is_refused_before_any_work(monkeypatch, tmp_path):
    skip_without_training_stack()  # the refusals are the shipped ppo: model's
    monkeypatch.setattr(leaderboard, "run_units", lambda *a, **k: pytest.fail("work started"))
    with pytest.raises(ValueError, match="cannot run scenario 'paper-3uav'"):
        leaderboard.main(
            ["--scenarios", "paper-3uav", "--policies", "feedback", f"ppo:{SHIPPED}", "--out", str(tmp_path)]
        )
    with pytest.raises(ValueError, match="refusing to score it on seeds 0…9"):
        leaderboard.main(
            [
                "--scenarios",
                "paper-2uav",
                "--policies",
                f"ppo:{SHIPPED}",
                "--seed",
                "0",
                "--episodes",
                "10",
                "--out",
                str(tmp_path),
            ]
        )


def _policy_module(tmp_path, monkeypatch, body):
    mod = tmp_path / "lbtest_policies.py"
    mod.write_text(textwrap.dedent(body))
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("lbtest_policies", None)


def test_nan_policy_fails_clearly_and_nothing_is_ranked(tmp_path, monkeypatch):
    _policy_module(
        tmp_path,
        monkeypatch,
        """
        import numpy as np
        from baselines.policy import Policy

        class NaNPolicy(Policy):
            def decide(self, team, obs):
                return np.full(team["uav_states"].shape[:2] + (2,), np.nan)
    """,
    )
    out = tmp_path / "out"
    with pytest.raises(ValueError, match="(?i)nan|finite"):
        leaderboard.main(
            [
                "--scenarios",
                "paper-2uav",
                "--policies",
                "feedback",
                "lbtest_policies:NaNPolicy",
                "--episodes",
                "2",
                "--set",
                "horizon=20",
                "--backend",
                "serial",
                "--no-progress",
                "--out",
                str(out),
            ]
        )
    assert not (out / "leaderboard.md").exists() and not (out / "leaderboard.json").exists()
    assert (out / ".lock").read_text() == ""  # released


def test_ctrl_c_writes_partial_results_marked_partial(tmp_path, monkeypatch):
    # Ctrl-C lands while the third episode batch runs (the serial backend's own handling turns it
    # into what finished)
    real, calls = backends.run_episodes, []

    def interrupted_third(*args, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kw)

    monkeypatch.setattr(backends, "run_episodes", interrupted_third)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:  # 30 episodes = random's 2 chunks, then pursuit's 1: 2 of 3 batches finish
        leaderboard.main(
            [
                "--task",
                "approach-2",
                "--policies",
                "random",
                "pursuit",
                "--episodes",
                "30",
                "--set",
                "horizon=20",
                "--backend",
                "serial",
                "--out",
                str(out),
            ]
        )
    assert e.value.code == 130
    assert "PARTIAL RESULTS" in (out / "leaderboard.md").read_text()
    rec = _strict(out / "leaderboard.json")
    assert rec["partial"] is True
    assert [len(v) for v in rec["episodes"]["approach-2"].values()] == [30]  # random's two chunks
    assert (out / ".lock").read_text() == ""  # released


def test_a_lost_worker_writes_what_finished_marked_partial_and_fails(tmp_path, monkeypatch):
    """The pool reports a dead worker (``backends.WorkerLost``, tested against a real kill -9 in
    test_backends): the finished batches are written, marked PARTIAL with the reason, exit 1."""
    real = backends.run_tasks

    def lose_the_second(jobs, **kw):
        done = real(jobs[:1], backend="serial")
        raise backends.WorkerLost(done + [None] * (len(jobs) - 1), "SIGKILL")

    monkeypatch.setattr(backends, "run_tasks", lose_the_second)
    out = tmp_path / "out"
    argv = ["--task", "approach-2", "--policies", "random", "pursuit", "--episodes", "30"]
    with pytest.raises(SystemExit) as e:
        leaderboard.main(argv + ["--set", "horizon=20", "--no-progress", "--out", str(out)])
    assert e.value.code == 1
    md = (out / "leaderboard.md").read_text()
    assert "PARTIAL RESULTS" in md and "a worker process died (SIGKILL)" in md
    rec = _strict(out / "leaderboard.json")
    assert rec["partial"] is True and rec["partial_why"].startswith("a worker process died")
    assert [len(v) for v in rec["episodes"]["approach-2"].values()] == [25]  # random's first chunk


def test_a_second_run_into_the_same_out_is_refused_and_a_dead_holder_frees_it(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    argv = ["--task", "approach-2", "--policies", "feedback", "--episodes", "1", "--set", "horizon=5"]
    argv += ["--backend", "serial", "--no-progress", "--out", str(out)]
    # another process holds the lock (as a live run does), then dies without a word (kill -9)
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from pathlib import Path; from baselines import outputs\n"
            "with outputs.out_lock(Path(sys.argv[1])):\n    print('held', flush=True); time.sleep(60)",
            str(out),
        ],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(SystemExit, match=f"another leaderboard run \\(pid {holder.pid}\\)"):
            leaderboard.main(argv)
    finally:
        holder.kill()
        holder.wait()
    leaderboard.main(argv)  # the kernel freed the dead holder's lock: nothing stale to take over
    assert (out / "leaderboard.md").exists() and (out / ".lock").read_text() == ""


def test_help_describes_every_option_and_its_default():
    text = leaderboard.build_parser().format_help()
    usage, _, body = text.partition("\n\n")
    # the --help text, option by option: an entry opens at column 2, its help wraps deeper
    entries, current = {}, None
    for line in body.splitlines():
        opened = re.match(r"  (?:-\w, )?(--[\w-]+)", line)
        if opened:
            current = opened.group(1)
            entries[current] = line
        elif current and line.startswith("    "):
            entries[current] += " " + line.strip()
        else:
            current = None
    assert set(re.findall(r"--[\w-]+", usage)) == set(entries) - {"--help"}  # every option has an entry
    for option, entry in entries.items():
        assert option == "--help" or "default" in entry, entry
    assert "200000" in text and "approach-2" in text


# -- the README's commands, small -----------------------------------------------------------------
def test_readme_full_run_skips_the_two_uav_model_on_other_scenarios(tmp_path):
    """`python -m baselines.leaderboard --episodes 200` crashed at ~28 % on paper-3uav."""
    skip_without_training_stack()
    r = _cli(
        "--episodes",
        "2",
        "--set",
        "horizon=30",
        "--scenarios",
        "paper-2uav",
        "paper-3uav",
        "--out",
        str(tmp_path / "all"),
        "--no-progress",
        "--workers",
        "1",
        "--no-figures",
    )
    assert r.returncode == 0, r.stderr
    assert "note: skipping ppo:ppo_paper-2uav on paper-3uav" in r.stderr
    md = (tmp_path / "all" / "leaderboard.md").read_text()
    assert "`ppo:ppo_paper-2uav` skipped on paper-3uav" in md
    rec = _strict(tmp_path / "all" / "leaderboard.json")
    assert (
        "ppo:ppo_paper-2uav" in rec["summary"]["paper-2uav"]
        and "ppo:ppo_paper-2uav" not in rec["summary"]["paper-3uav"]
    )


def test_readme_custom_policy_and_suite_commands(tmp_path, monkeypatch):
    _policy_module(
        tmp_path,
        monkeypatch,
        """
        from baselines.policy import Policy

        class MyPolicy(Policy):
            def decide(self, team, obs):
                return self.command(team, team["uav_states"][..., 2])
    """,
    )
    env = {**ENV, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ENV.get('PYTHONPATH', '')}"}
    cmd = [
        sys.executable,
        "-m",
        "baselines.leaderboard",
        "--scenarios",
        "paper-4uav",
        "--policies",
        "feedback",
        "rho",
        "lbtest_policies:MyPolicy",
        "--episodes",
        "2",
        "--set",
        "horizon=20",
        "sigma_theta=0.005",
        "p_detect=0.9",
        "--out",
        str(tmp_path / "mine"),
        "--no-progress",
        "--workers",
        "1",
        "--no-figures",
    ]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stderr
    assert "| lbtest_policies:MyPolicy |" in r.stdout
    r = _cli(
        "--suite",
        "--policies",
        "feedback",
        "lgvf",
        "--episodes",
        "2",
        "--set",
        "horizon=20",
        "--out",
        str(tmp_path / "suite"),
        "--no-progress",
        "--workers",
        "1",
        "--no-figures",
    )
    assert r.returncode == 0, r.stderr
    md = (tmp_path / "suite" / "leaderboard.md").read_text()
    assert "## Summary (policies × tasks)" in md and "## Summary" in r.stdout
    assert all(f"## {t}" in md for t in tasks.names())


@pytest.mark.slow
def test_demo_flags_the_ppo_models_standoff_violations(tmp_path):
    """`make demo` at full horizon: the PPO model closes in over the target and is marked."""
    r = _cli("--quick", "--episodes", "4", "--out", str(tmp_path), "--no-progress", "--workers", "2")
    assert r.returncode == 0, r.stderr
    row = _strict(tmp_path / "leaderboard.json")["summary"]["approach-2"]["ppo:ppo_paper-2uav"]
    assert row["violations"] == 4 and row["excluded"] and row["rank"] is None and row["min_range_min_m"] < 5_000
    assert "| ✗ | ppo:ppo_paper-2uav |" in r.stdout


def test_evaluate_returns_records_and_the_wall_time_as_a_field(tmp_path):
    from baselines.evaluation import Evaluation

    ev = leaderboard.evaluate(
        ["pursuit", "feedback"],
        ["paper-2uav"],
        episodes=2,
        seed=7,
        overrides={"horizon": 20.0},
        backend="serial",
        workers=None,
        show_progress=False,
    )
    assert isinstance(ev, Evaluation) and not ev.partial
    assert isinstance(ev.wall_s, float) and ev.wall_s > 0
    # the scenario map holds scenarios only: no wall time among its keys
    assert list(ev) == ["paper-2uav"] and "_wall_s" not in ev and len(ev) == 1
    assert ev["paper-2uav"] is ev.results["paper-2uav"] and set(ev["paper-2uav"]) == {"pursuit", "feedback"}
    assert ev["paper-2uav"]["pursuit"]["seeds"] == [7, 8]
    args = {"seeds": [7, 8], "command": "test", "workers": None, "backend": "serial", "overrides": {"horizon": 20.0}}
    outputs.write_outputs(ev, tmp_path, args, reference="feedback", write_figures=False)
    rec = _strict(tmp_path / "leaderboard.json")
    assert rec["wall_s"] == ev.wall_s and rec["partial"] is False
    assert list(rec["episodes"]["paper-2uav"]) == ["pursuit", "feedback"]
    # a plain mapping of the same results writes the same tables, the wall time unknown
    outputs.write_outputs(dict(ev), tmp_path / "plain", args, reference="feedback", write_figures=False)
    plain = _strict(tmp_path / "plain" / "leaderboard.json")
    assert plain["summary"] == rec["summary"] and plain["episodes"] == rec["episodes"]
    assert plain["wall_s"] is None  # NaN, written as JSON's missing number


@pytest.mark.slow
def test_general_model_keeps_its_card_claims_on_ten_held_out_seeds(tmp_path):
    """The shipped ppo_general against feedback guidance, paired on the first 10 evaluation seeds
    (its card: 50 seeds, 10 tasks): below feedback on approach-2, approach-3 and maneuver-3, and
    no episode breaking either rule there."""
    from baselines import stats

    r = _cli(
        "--task",
        "approach-2",
        "approach-3",
        "maneuver-3",
        "--policies",
        "feedback",
        "ppo:ppo_general",
        "--episodes",
        "10",
        "--out",
        str(tmp_path),
        "--no-progress",
        "--workers",
        "2",
        "--no-figures",
    )
    assert r.returncode == 0, r.stderr
    episodes = _strict(tmp_path / "leaderboard.json")["episodes"]

    def headline(task, policy):
        return [e["seed"] for e in episodes[task][policy]], [e["headline"] for e in episodes[task][policy]]

    for task in ("approach-2", "approach-3", "maneuver-3"):
        (seeds, mine), (ref_seeds, theirs) = headline(task, "ppo:ppo_general"), headline(task, "feedback")
        diff = stats.paired(mine, theirs, seeds=seeds, reference_seeds=ref_seeds).diff
        assert diff.hi < 0, (task, diff)
        assert not any(e["violation"] for e in episodes[task]["ppo:ppo_general"])


def test_episodes_beyond_memory_are_refused_before_any_work():
    """--episodes 1e9 once built a billion-seed list and every table's series: now a usage error
    naming the memory it would need, checked inside a 2 GB address-space cap."""
    pre = "import resource; resource.setrlimit(resource.RLIMIT_AS, (2 * 2**30, 2 * 2**30))\n"
    code = (
        pre
        + "from baselines import leaderboard\nleaderboard.main(['--episodes', '1000000000', '--no-progress'], exit_on_bad_input=True)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and "more than half this machine's memory" in r.stderr and "at most" in r.stderr, r.stderr[
        -1500:
    ]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--set", "name=5"], "'name' is the preset's own name"),
        (["--policies", "ppo:ppo_paper-2uav[decision_interval=0]"], "decision_interval=0 must be an integer >= 1"),
        (["--policies", "ppo:ppo_paper-2uav[decision_interval=-3]"], "decision_interval=-3 must be an integer >= 1"),
        (["--policies", "ppo:ppo_paper-2uav[deterministic=maybe]"], "deterministic='maybe' must be true or false"),
        (["--policies", "baselines.policy:Policy"], "does not implement decide"),
        (["--out", ""], "--out must name a folder"),
        (["--out", "/proc/uavtrack-cannot-write"], "cannot write there"),
    ],
)
def test_bad_input_is_refused_before_any_episode_runs(tmp_path, monkeypatch, capsys, extra, message):
    """Each was a traceback mid-run (or, for --out '', outputs in the current directory)."""
    if any(a.startswith("ppo:") for a in extra):
        pytest.importorskip("stable_baselines3")  # the ppo: checks need the model to load
    monkeypatch.chdir(tmp_path)
    ran = []
    monkeypatch.setattr(backends, "run_tasks", lambda *a, **k: ran.append(1))
    argv = ["--task", "approach-2", "--episodes", "2", "--no-progress", "--policies", "feedback"]
    with pytest.raises(SystemExit) as e:
        leaderboard.main(argv + extra, exit_on_bad_input=True)
    assert e.value.code != 0 and not ran
    assert message in str(e.value.code) + capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing written


def test_a_horizon_shorter_than_the_window_is_said_in_the_table(tmp_path):
    out = tmp_path / "out"
    argv = ["--task", "approach-2", "--policies", "feedback", "--episodes", "1", "--set", "horizon=100"]
    leaderboard.main(argv + ["--backend", "serial", "--no-progress", "--no-figures", "--out", str(out)])
    assert "0–100 s (the task's 0–800 s window, cut at a 100 s horizon)" in (out / "leaderboard.md").read_text()
