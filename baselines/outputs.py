"""The leaderboard's files: one output set (md, csv, json, figures, the HTML page) written as a whole.

:func:`write_outputs` stages the whole set in a private folder inside ``--out``, then moves it
into place file by file, the tables last, each stamped with one ``run_id``; :func:`read_outputs`
refuses a folder whose tables disagree. :func:`out_lock` keeps two runs from writing into one
folder at once.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import platform
import re
import shutil
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path

import numpy as np

import uavtrack_env

from . import figures, report, tasks
from .atomic import write_json, write_text
from .evaluation import Evaluation, episode_records
from .ranking import Unit, headline_values, unit_summary
from .specs import DEFAULT_REFERENCE
from .tables import (
    ALL_METRICS_NOTE,
    MIN_EPISODES_FOR_CI,
    READING,
    markdown_table,
    ranked_table,
    rules_text,
    small_sample_note,
    suite_table,
)

SCHEMA = "uavtrack-leaderboard/2"
LOCK_NAME = ".lock"
#: The tables of one output set, in the order they are moved into place (the json last).
OUTPUT_TABLES = ("leaderboard.csv", "leaderboard.md", "leaderboard.json")
#: Name prefix of the staging folder a set is written into before it is published.
STAGING_PREFIX = ".staging-"


@contextlib.contextmanager
def out_lock(out: Path):
    """Hold ``out/.lock`` while a run writes into ``out``; refuse a folder another live run holds.

    The lock is ``fcntl.flock`` on a file that is never removed: the kernel gives it to one
    holder at a time and frees it when that process ends, however it ends (a crash or
    ``kill -9`` leaves nothing stale to take over), and no path is unlinked that another run may
    have just opened. The holder's pid is written into the file after it holds the lock, for the
    refusal's message only. (flock is advisory and local: an ``--out`` on a network file system
    may not see another machine's lock.)
    """
    import fcntl

    out.mkdir(parents=True, exist_ok=True)
    lock = out / LOCK_NAME
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
    except IsADirectoryError:
        raise SystemExit(f"{lock} is a directory, not a lock file: remove it or use another --out") from None
    except OSError as e:
        raise SystemExit(f"cannot open the lock file {lock}: {e.strerror}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise SystemExit(
                f"another leaderboard run (pid {holder}) is writing into {out}; wait for it or use another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        try:
            yield lock
        finally:
            os.ftruncate(fd, 0)  # released: no pid to name
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


#: CSV column order: identity, the headline with its interval, the rules, then the rest (alphabetical)
CSV_FIRST = (
    ("rank", "tied", "excluded", "reference"),
    ("headline_mean", "headline_lo", "headline_hi", "headline_n", "vs_ref_diff", "vs_ref_lo", "vs_ref_hi"),
    (
        "violations",
        "violation_rate",
        "standoff_violations",
        "arrival_violations",
        "standoff_m",
        "min_range_min_m",
        "arrival_radius_m",
        "arrival_rate",
        "arrival_time_median_s",
        "far_range_window_max_m",
        "far_range_end_max_m",
    ),
)


def _csv(summaries: dict, run_id: str = "") -> str:
    present = {k for rows in summaries.values() for r in rows.values() for k in r if k != "anees_band"}
    first = [k for group in CSV_FIRST for k in group if k in present]
    keys = first + sorted(present - set(first))
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["task", "policy"] + keys + ["run_id"])
    for key, rows in summaries.items():
        for p, r in rows.items():
            w.writerow([key, p] + ["" if r.get(k) is None else r.get(k) for k in keys] + [run_id])
    return buf.getvalue()


def write_outputs(
    results: Evaluation | Mapping[str, dict],
    out: Path,
    args_dict: dict,
    *,
    units: list[Unit] | None = None,
    reference: str | None = DEFAULT_REFERENCE,
    allow_violations: bool = False,
    replay: list[str] | None = None,
    wall: float | None = None,
    partial: bool | None = None,
    write_figures: bool = True,
) -> tuple[dict, list[Path]]:
    """Write md/csv/json/figures (and replays) as one set; returns ``(summaries, figure paths)``.

    The whole set is first written into a private staging folder inside ``out`` (so a full
    disk or an error fails before any file of ``out`` changes), then moved into place file by
    file with ``os.replace``, the three tables last. Every table carries the same ``run_id``
    (:func:`new_run_id`); :func:`read_outputs` refuses a folder whose tables disagree (what a
    crash between two renames would leave).

    ``results``: an :class:`Evaluation` (its wall time and partial flag are the defaults of
    ``wall`` and ``partial``) or a plain ``{key: {label: merged result}}`` (wall time unknown).
    """
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
    try:
        summaries, staged = _stage_outputs(
            results,
            stage,
            args_dict,
            units=units,
            reference=reference,
            allow_violations=allow_violations,
            replay=replay,
            wall=wall,
            partial=partial,
            write_figures=write_figures,
        )
        figs = _publish(stage, out, staged)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return summaries, figs


def new_run_id() -> str:
    """A fresh id for one output set: UTC time to the second and 8 random hex digits."""
    import uuid

    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + uuid.uuid4().hex[:8]


def _publish(stage: Path, out: Path, figures_staged: list[Path]) -> list[Path]:
    # figures and replays first, the tables last: until the json lands, readers see the old set
    moved = []
    for src in figures_staged:
        dest = out / src.relative_to(stage)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dest)
        moved.append(dest)
    for name in OUTPUT_TABLES:
        os.replace(stage / name, out / name)
    return moved


def read_outputs(out: str | os.PathLike) -> dict:
    """Load ``out/leaderboard.json`` after checking that the md, csv and json are one run's set.

    Raises ``ValueError`` naming each table's ``run_id`` where they differ or one is missing (a
    set mixed by a crash while it was being moved into place, or files of an older version).
    """
    out = Path(out)
    for name in OUTPUT_TABLES:
        if not (out / name).is_file():
            raise ValueError(f"{out / name} is missing: {out} does not hold a complete leaderboard output set")
    md = re.search(r"run id `([^`]+)`", (out / "leaderboard.md").read_text(encoding="utf-8", errors="replace"))
    with open(out / "leaderboard.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    try:
        record = json.loads((out / "leaderboard.json").read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{out / 'leaderboard.json'} is not valid JSON: {e}") from None
    csv_ids = {r.get("run_id") or None for r in rows}
    ids = {
        "leaderboard.md": md.group(1) if md else None,
        "leaderboard.csv": csv_ids.pop() if len(csv_ids) == 1 else None,
        "leaderboard.json": record.get("run_id") if isinstance(record, dict) else None,
    }
    if not rows:  # a run that ranked nothing: the csv is a bare header and cannot disagree
        ids["leaderboard.csv"] = ids["leaderboard.json"]
    if None in ids.values() or len(set(ids.values())) != 1:
        listing = ", ".join(f"{k}: {v or 'no run id'}" for k, v in ids.items())
        raise ValueError(f"{out} holds a mixed or unstamped output set ({listing}); rerun the leaderboard into it")
    return record


def _stage_outputs(
    results, out, args_dict, *, units, reference, allow_violations, replay, wall, partial, write_figures
):
    # everything write_outputs publishes, written into the staging folder ``out``
    from . import replay as replays

    run_id = new_run_id()
    if wall is None:
        wall = results.wall_s if isinstance(results, Evaluation) else float("nan")
    if partial is None:
        partial = results.partial if isinstance(results, Evaluation) else False
    why = results.why if isinstance(results, Evaluation) else ""
    if units is None:
        units = [
            Unit(k, k, dict(args_dict.get("overrides", {})), tasks.WHOLE_EPISODE, policies={p: p for p in pols})
            for k, pols in results.items()
        ]
    summaries, orders, md, figs = {}, {}, [], []
    replays_html = {}
    seeds = args_dict["seeds"]
    md.append("# uavtrack leaderboard\n")
    if partial:
        md.append(
            f"> **PARTIAL RESULTS: the run was interrupted{' (' + why + ')' if why else ''}.** Only the episode batches that finished "
            "are included; policies may have fewer episodes than asked (see n), and comparisons use "
            "the seeds both policies finished.\n"
        )
    md.append(
        f"{len(seeds)} episodes per policy and task, held-out seeds {seeds[0]}…{seeds[-1]}; "
        f"uavtrack {uavtrack_env.__version__}; run id `{run_id}`. Regenerate: `{args_dict['command']}`\n"
    )
    md.append(READING)
    if len(seeds) < MIN_EPISODES_FOR_CI:
        md.append(small_sample_note(len(seeds)) + "\n")
    for u in units:
        pols = results.get(u.key, {})
        for p, why in u.skipped.items():
            md.append(f"- note: `{p}` skipped on {u.key}: {why}")
        if u.skipped:
            md.append("")
        if not pols:
            continue
        rows, order = unit_summary(u, pols, reference, allow_violations)
        summaries[u.key], orders[u.key] = rows, order
        sc = u.build()
        w = f"{u.window[0]:.0f}–{u.window[1]:.0f} s" if u.window[1] is not None else "the whole episode"
        if u.window[1] is not None and sc.horizon < u.window[1]:
            # a --set horizon shorter than the task's window: say what the numbers cover
            w = f"{u.window[0]:.0f}–{sc.horizon:g} s (the task's {w} window, cut at a {sc.horizon:g} s horizon)"
        rule = rules_text(sc)
        md.append(f"## {u.key}\n")
        label = tasks.HEADLINE_LABELS[u.metric].split(" [")[0]
        md.append(f"Scenario `{sc.name}` ({sc.n_uavs} UAVs); headline: {label} over {w}; rules: {rule}.\n")
        md.append(ranked_table(rows, order) + "\n")
        md.append(ALL_METRICS_NOTE)
        md.append(markdown_table(rows, order) + "\n")
        with_tracks = {p: pols[p] for p in order if "tracks" in pols[p]}
        paths = []
        if write_figures:  # the page is written with the figures: its replays only then
            replays_html[u.key] = {
                p: report.replay_data(with_tracks[p]["tracks"], dt=sc.dt, standoff=sc.standoff) for p in with_tracks
            }
            paths = figures.all_figures(with_tracks, out / "figures", u.key, dt=sc.dt) if with_tracks else []
            per_seed = {p: headline_values(pols[p], u.window, u.metric) for p in order}
            paths.append(
                figures.distribution(
                    per_seed,
                    out / "figures" / f"{u.key}_distribution.png",
                    f"{u.key}: per-seed {label} ({w})",
                    marked={p for p in order if rows[p]["violations"]},
                )
            )
        for p in order if replay == [] else [q for q in (replay or []) if q in with_tracks]:
            if p in with_tracks:
                path = out / "replays" / f"{u.key}_{_file_safe(p)}.gif"
                paths.append(
                    replays.write_gif(
                        with_tracks[p]["tracks"], path, title=f"{p} on {u.key}", dt=sc.dt, standoff=sc.standoff
                    )
                )
        figs += paths
        md.append("\n".join(f"![{p.stem}]({p.relative_to(out).as_posix()})" for p in paths) + "\n")
    if len(units) > 1 and summaries:
        md.insert(3, "## Summary (policies × tasks)\n\n" + suite_table(summaries, units) + "\n")
    md.append(
        f"Wall time: {wall:.1f} s on {platform.processor() or platform.machine()}, "
        f"{args_dict['workers'] or 'all'} workers ({args_dict['backend']} backend).\n"
    )
    write_text(out / "leaderboard.md", "\n".join(md))
    if write_figures:  # the page embeds the figures: without them it would say less than the md
        figs.append(report.write_report(out / "leaderboard.html", "\n".join(md), out, replays_html, run_id))
    write_text(out / "leaderboard.csv", _csv(summaries, run_id))
    record = {
        "schema": SCHEMA,
        "run_id": run_id,
        "version": uavtrack_env.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "config": args_dict,
        "partial": partial,
        "partial_why": why,
        "wall_s": wall,
        "seed_split": {
            "train": [tasks.TRAIN_SEEDS.start, tasks.TRAIN_SEEDS.stop - 1],
            "validation": [tasks.VALIDATION_SEEDS.start, tasks.VALIDATION_SEEDS.stop - 1],
            "evaluation": [tasks.EVAL_SEEDS.start, tasks.EVAL_SEEDS.stop - 1],
        },
        "tasks": {
            u.key: {
                "task": u.task.as_dict() if u.task else None,
                "scenario_name": u.scenario,
                "window": list(u.window),
                "metric": u.metric,
                "seeds": seeds,
                "reference": next((r["reference"] for r in summaries.get(u.key, {}).values()), None),
                "ranking": orders.get(u.key, []),
                "policies": u.policies,
                "skipped": u.skipped,
            }
            for u in units
        },
        "scenarios": {u.key: u.build().to_dict() for u in units},
        "summary": summaries,
        "episodes": {
            u.key: {p: _records(r, u.window, u.metric) for p, r in results.get(u.key, {}).items()} for u in units
        },
    }
    write_json(out / "leaderboard.json", record)
    return summaries, figs


def _records(res: dict, window: tuple, metric: str = "pos_rms") -> list[dict]:
    # per-episode records with the headline value the CIs and pairings were computed from
    head = headline_values(res, window, metric)
    return [{**rec, "headline": float(h)} for rec, h in zip(episode_records(res, window), head)]


def _file_safe(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)
