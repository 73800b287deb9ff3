"""The reproduction page: its command line, its statistics and a small end-to-end run."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from baselines import experiments, reproduce


@pytest.mark.parametrize(
    "argv,needle",
    [
        (["--episodes", "0"], "--episodes must be an integer >= 1, got 0"),
        (["--episodes", "-5"], "--episodes must be an integer >= 1, got -5"),
        (["--episodes", "2.5"], "--episodes must be an integer >= 1, got '2.5'"),
        (["--seed", "-1"], "--seed must be an integer >= 0, got -1"),
        (["--workers", "0"], "--workers must be an integer >= 1, got 0"),
        (["--backend", "gpu"], "invalid choice: 'gpu'"),
    ],
)
def test_bad_numbers_fail_before_any_work(argv, needle, monkeypatch, capsys, tmp_path):
    def no_work(*a, **k):
        raise AssertionError("work started on bad input")

    monkeypatch.setattr(experiments, "execute", no_work)
    with pytest.raises(SystemExit) as exc:
        reproduce.main(argv + ["--out", str(tmp_path / "o")])
    assert exc.value.code == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_help_gives_every_option_with_its_default(capsys):
    with pytest.raises(SystemExit):
        reproduce.main(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for opt, default in [
        ("--episodes", "200"),
        ("--seed", "0"),
        ("--workers", "None"),
        ("--backend", "process"),
        ("--out", "out/reproduce"),
    ]:
        assert opt in text and f"(default: {default})" in text, opt
    assert "--out docs" in text
    # the committed page is written only when asked for
    assert reproduce.build_parser().parse_args([]).out == "out/reproduce"


def _fake(sq: np.ndarray, dt: float = 1.0) -> dict:
    return {"series": {"pos_sq": sq, "vel_sq": sq / 100.0}, "dt": dt, "seeds": list(range(len(sq)))}


def test_window_and_until_rms_against_direct_sums():
    rng = np.random.default_rng(0)
    sq = rng.uniform(0, 50, (5, 30))
    res = _fake(sq, dt=2.0)  # 30 steps of 2 s: step k ends at 2(k+1) s
    got = experiments.window_rms(res, "pos_sq", 10.0, 40.0)
    want = [math.sqrt(np.mean(sq[m, 5:20])) for m in range(5)]
    assert np.allclose(got, want)
    assert np.allclose(experiments.window_rms(res, "vel_sq"), np.sqrt(sq.mean(axis=1) / 100.0))
    t_end = np.array([2.0, 10.0, 60.0, 100.0, 0.0])  # the last clamps to one step, 100 s to the horizon
    got = experiments.until_rms(res, "pos_sq", t_end)
    want = [math.sqrt(np.mean(sq[m, :k])) for m, k in enumerate([1, 5, 30, 30, 1])]
    assert np.allclose(got, want)


def test_cut_is_the_paired_ratio_of_means():
    rng = np.random.default_rng(1)
    ref = rng.uniform(10, 20, 60)
    exact = experiments.cut(0.4 * ref, ref)  # every seed 60 % lower: a zero-width interval
    assert np.isclose(exact.mean, 60.0) and np.isclose(exact.lo, 60.0) and np.isclose(exact.hi, 60.0)
    noisy = 0.5 * ref + rng.normal(0, 1.0, 60)
    est = experiments.cut(noisy, ref)
    assert np.isclose(est.mean, 100 * (1 - noisy.mean() / ref.mean()))
    assert est.lo < est.mean < est.hi and est.lo > 40 and est.hi < 60
    # pairing: the same values shuffled across seeds give a wider interval
    shuffled = experiments.cut(rng.permutation(noisy), ref)
    assert (shuffled.hi - shuffled.lo) > (est.hi - est.lo)


def _cheap_plan():
    # RHO is the one slow policy; the page's plumbing does not depend on which policy runs
    return [replace(r, policy="pursuit") if r.policy == "rho" else r for r in _REAL_PLAN()]


_REAL_PLAN = experiments.plan


def _check_page(out):
    page = (out / "results.md").read_text()
    assert page.startswith("# Reproducing the paper")
    claims = page.split("## Claims", 1)[1].split("\n## ", 1)[0]
    header = "| claim | paper | ours (95 % CI) | same direction? | ours / paper | set-up |"
    assert header in claims
    rows = [ln for ln in claims.splitlines() if ln.startswith("| ") and ln != header]
    assert len(rows) >= 12
    for row in rows:
        assert len(row.strip("|").split(" | ")) == 6, row
    for needle in (
        "52.2 %",
        "55.2 %",
        "0-800 s",
        "100-800 s",
        "until a UAV reaches R0",
        "whole episode",
        "nats",
        "σ²_a",
        "ANEES",
        "60°",
        "--out docs",
    ):
        assert needle in page, needle
    data = json.loads(
        (out / "results.json").read_text(),
        parse_constant=lambda c: pytest.fail(f"non-JSON constant {c} in results.json"),
    )
    assert len(data["claims"]) == len(rows) and data["episodes"] == 2
    shown = [ln.split("](figures/", 1)[1].rstrip(")") for ln in page.splitlines() if "](figures/" in ln]
    # every figure written is on the page and every one on the page was written (none: a vacuous loop)
    assert shown and sorted(shown) == sorted(f.name for f in (out / "figures").glob("*.png"))
    for name in shown:
        assert (out / "figures" / name).stat().st_size > 0, name
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]


def test_small_run_writes_the_page_and_its_claims_table(tmp_path, monkeypatch):
    """The README's command at 2 episodes (RHO swapped for pursuit to keep it quick), serial."""
    monkeypatch.setattr(experiments, "plan", _cheap_plan)
    drawn, real_figures = {}, experiments.figures_for
    monkeypatch.setattr(
        experiments, "figures_for", lambda res, out_fig: drawn.setdefault("figs", real_figures(res, out_fig))
    )
    out = tmp_path / "page"
    reproduce.main(["--episodes", "2", "--out", str(out), "--backend", "serial", "--no-progress"])
    _check_page(out)
    # the page is rendered from its numbers alone: results.json, read back, renders the same page
    data = json.loads((out / "results.json").read_text())
    seeds = list(range(data["seed"], data["seed"] + data["episodes"]))
    assert experiments.render(data, drawn["figs"], seeds) == (out / "results.md").read_text()


@pytest.mark.slow
def test_readme_command_end_to_end(tmp_path):
    """``python -m baselines.reproduce`` as the README gives it, at 2 episodes, RHO included."""
    out = tmp_path / "page"
    reproduce.main(["--episodes", "2", "--out", str(out), "--workers", "2", "--no-progress"])
    _check_page(out)
