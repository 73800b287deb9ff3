"""Shared helpers for the benchmark scripts: timing, machine info, profiles, JSON.

Every figure is measured side by side with its peer *in the same run*: the cases of a
benchmark are run in interleaved rounds (``A B``, then ``B A``, ...), after a warm-up, and
each round gives one rate per case and one ratio. The reported figure is the median over
the rounds (>= 5 in a full run), and the ratio is the median of the per-round ratios, so a
burst of load from another process hits both sides of a round alike.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
QUICK_RESULTS = RESULTS / "quick"  # --quick runs write here, never over the figures of record

if str(ROOT) not in sys.path:  # run as ``python benchmarks/bench_x.py`` from anywhere
    sys.path.insert(0, str(ROOT))

#: packages whose versions every result records (missing ones are recorded as None)
PACKAGES = (
    "uavtrack",
    "numpy",
    "scipy",
    "torch",
    "gymnasium",
    "pettingzoo",
    "stable_baselines3",
    "SuperSuit",
    "mpe2",
    "vmas",
    "pyinstrument",
    "jax",
    "jaxlib",
    "jaxmarl",
)

THREAD_VARS = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "XLA_FLAGS",
    "VECLIB_MAXIMUM_THREADS",
)


#: Set by ``make bench``: a peer that does not import is an error there, not a skipped figure.
REQUIRE_PEERS_VAR = "UAVTRACK_BENCH_REQUIRE_PEERS"


def peers_required() -> bool:
    """True when a missing peer must fail the benchmark (``make bench`` sets it)."""
    return os.environ.get(REQUIRE_PEERS_VAR, "") not in ("", "0")


def have_peer(modules: tuple[str, ...], name: str, hint: str, notes: dict) -> bool:
    """True when every module of a peer imports; else a note under ``notes[name]`` saying why and
    ``hint`` (how to install it), or the ImportError itself where peers are required."""
    import importlib

    try:
        for m in modules:
            importlib.import_module(m)
    except ImportError as e:
        if peers_required():
            raise
        notes[name] = f"{name} not installed ({e}); {hint}"
        return False
    return True


def simple_spread():
    """MPE2's ``simple_spread`` module under whichever versioned name the installed mpe2 has.

    mpe2 1.2 renamed ``simple_spread_v3`` to ``simple_spread_v4``; the newest name wins. An mpe2
    without either raises ``ImportError`` naming what it has.
    """
    import importlib.util

    import mpe2

    for name in ("simple_spread_v4", "simple_spread_v3"):
        # find first, then import: an ImportError from inside the module (a missing dependency)
        # must surface as itself, not as "no such name"
        if importlib.util.find_spec(f"mpe2.{name}") is not None:
            return importlib.import_module(f"mpe2.{name}")
    have = sorted(n for n in dir(mpe2) if n.startswith("simple_spread"))
    raise ImportError(f"mpe2 {getattr(mpe2, '__version__', '?')} has no simple_spread_v3/_v4 (it has {have})")


def parser(description: str) -> argparse.ArgumentParser:
    """The options every benchmark script takes."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="a fast smoke run (fewer, shorter repeats)")
    p.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="timed rounds (default 5, 7 for the vector and PPO figures; 2 with --quick)",
    )
    p.add_argument("--no-profile", action="store_true", help="skip the pyinstrument profile of a missed target")
    p.add_argument(
        "--out",
        default=None,
        help="JSON path (default benchmarks/results/<name>.json, benchmarks/results/quick/<name>.json with --quick)",
    )
    return p


def results_dir(args) -> Path:
    """Where this run's JSON and profiles go: results/, or results/quick/ for --quick."""
    d = QUICK_RESULTS if getattr(args, "quick", False) else RESULTS
    d.mkdir(parents=True, exist_ok=True)
    return d


def repeats(args, default: int = 5) -> int:
    """Timed rounds: ``--repeats`` or ``default`` (2 with ``--quick``)."""
    return args.repeats if args.repeats else (2 if args.quick else default)


# -- machine ---------------------------------------------------------------------------
def version(pkg: str) -> str | None:
    try:
        return md.version(pkg)
    except md.PackageNotFoundError:
        return None


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def blas_info() -> str | None:
    try:
        import numpy as np

        cfg = np.show_config(mode="dicts")
        blas = cfg.get("Build Dependencies", {}).get("blas", {})
        return f"{blas.get('name')} {blas.get('version')}"
    except Exception:  # noqa: BLE001 - informative only
        return None


def thread_settings() -> dict:
    """Thread counts in force: torch intra/inter-op, the usual env variables, the BLAS."""
    out: dict = {v: os.environ.get(v) for v in THREAD_VARS}
    torch = sys.modules.get("torch")  # recorded where this process uses torch, not imported for it
    out["torch_num_threads"] = torch.get_num_threads() if torch else "torch not loaded"
    out["torch_num_interop_threads"] = torch.get_num_interop_threads() if torch else None
    out["numpy_blas"] = blas_info()
    return out


def loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def git_state() -> dict:
    """The commit measured, and whether the working tree differed from it."""
    import subprocess

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, timeout=10).stdout
        except (OSError, subprocess.SubprocessError):
            return ""

    dirty = [line[3:] for line in git("status", "--porcelain", "--untracked-files=no").splitlines() if line.strip()]
    return {"commit": git("rev-parse", "--short", "HEAD").strip() or None, "dirty": bool(dirty), "modified": dirty[:20]}


def machine_info() -> dict:
    """Versions, threads, CPU and load (the load is sampled again at the end of a run)."""
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
        "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "loadavg_start": loadavg(),
        "versions": {p: version(p) for p in PACKAGES},
        "threads": thread_settings(),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "git": git_state(),
    }


# -- timing ----------------------------------------------------------------------------
def summary(values: list[float]) -> dict:
    """Median, min, max and the samples."""
    return {
        "median": statistics.median(values),
        "min": min(values),
        "max": max(values),
        "samples": [float(v) for v in values],
    }


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    """Run ``fn`` once; returns ``(seconds, units)``.

    ``fn`` returns its units of work (default 1), or ``(units, seconds)`` when it timed
    itself (a worker process reporting its own clock, without the IPC).
    """
    t0 = time.perf_counter()
    res = fn()
    dt = time.perf_counter() - t0
    if isinstance(res, tuple):
        return float(res[1]), float(res[0])
    return dt, (1.0 if res is None else float(res))


SETTLE_S = 0.2  # idle seconds before each timed round (not timed)


def interleaved(cases: dict[str, Callable[[], object]], rounds: int, warmup: int = 1) -> dict:
    """Rates (units/s) of several cases measured in alternating-order rounds.

    ``cases``: name -> callable doing one timed chunk of work and returning its units (env
    steps, ...). Returns name -> summary of the per-round rates.
    """
    names = list(cases)
    for _ in range(warmup):
        for n in names:
            cases[n]()
    rates: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        order = names if r % 2 == 0 else names[::-1]
        for n in order:
            # let the previous engine's thread pools (OpenMP, XLA's) stop spinning first: their
            # busy-waiting workers would otherwise take the core from the next engine's round
            time.sleep(SETTLE_S)
            dt, units = timed(cases[n])
            rates[n].append(units / dt)
    return {n: summary(v) for n, v in rates.items()}


def ratio(ours: dict, peer: dict) -> dict:
    """Median of the per-round ratios ``ours / peer`` (rounds paired), with min and max."""
    rs = [a / b for a, b in zip(ours["samples"], peer["samples"]) if b > 0]
    return summary(rs) if rs else {"median": float("nan"), "min": float("nan"), "max": float("nan"), "samples": []}


def target(value: float, goal: float, higher_is_better: bool = True, unit: str = "") -> dict:
    """Met or missed, and by how much (the factor still to gain, > 1 when missed)."""
    met = value >= goal if higher_is_better else value <= goal
    factor = (goal / value if higher_is_better else value / goal) if value > 0 else float("inf")
    return {
        "goal": goal,
        "value": value,
        "met": bool(met),
        "unit": unit,
        "higher_is_better": higher_is_better,
        "shortfall_factor": None if met else factor,
    }


# -- profiles --------------------------------------------------------------------------
PROJECT_DIRS = ("uavtrack_env/", "baselines/", "training/")


def _is_project(path: str | None) -> bool:
    return bool(path) and any(d in path for d in PROJECT_DIRS) and "site-packages" not in path


def _package(path: str | None) -> str:
    """The top-level package a frame's file belongs to (self time grouped by it)."""
    if not path or path.startswith("<"):
        return "<built-in>"
    p = path.replace("\\", "/")
    if "site-packages/" in p:
        return p.split("site-packages/", 1)[1].split("/", 1)[0].removesuffix(".py")
    for d in PROJECT_DIRS:
        if "/" + d in p or p.startswith(d):
            return d.rstrip("/")
    if "/benchmarks/" in p:
        return "benchmarks"
    return "python stdlib"


def profile(
    fn: Callable[[], object], top: int = 10, interval: float = 0.0005, text_path: Path | None = None
) -> dict | None:
    """pyinstrument profile of ``fn()``: the top functions by self time, and the project
    functions by the time spent in them and in the library calls below them (numpy ...).

    Returns None when pyinstrument is not installed.
    """
    try:
        from pyinstrument import Profiler
    except ImportError:
        return None
    prof = Profiler(interval=interval)
    prof.start()
    try:
        fn()
    finally:
        prof.stop()
    session = prof.last_session
    root = session.root_frame()
    if root is None:
        return {"total_s": 0.0, "self": [], "project": []}
    total = root.time
    self_t: dict[str, float] = {}
    pkg_t: dict[str, float] = {}
    proj_t: dict[str, float] = {}
    proj_incl: dict[str, float] = {}

    def name(f) -> str:
        return f"{f.function} ({f.file_path_short}:{f.line_no})"

    def walk(f, proj_anc: str | None, seen: frozenset, parent_pkg: str = "<root>"):
        real = [c for c in f.children if not c.is_synthetic]
        st = f.time - sum(c.time for c in real)
        key = name(f)
        here = key if _is_project(f.file_path) else proj_anc
        pk = _package(f.file_path)
        if pk == "<built-in>":  # C code: charge it to the package whose Python called it
            pk = (
                "native"
                if parent_pkg == "<root>"
                else parent_pkg
                if parent_pkg.endswith("(native)")
                else f"{parent_pkg} (native)"
            )
        if st > 0:
            self_t[key] = self_t.get(key, 0.0) + st
            pkg_t[pk] = pkg_t.get(pk, 0.0) + st
            if here is not None:
                proj_t[here] = proj_t.get(here, 0.0) + st
        if _is_project(f.file_path) and key not in seen:
            proj_incl[key] = proj_incl.get(key, 0.0) + f.time
            seen = seen | {key}
        for c in real:
            walk(c, here, seen, pk)

    walk(root, None, frozenset())

    def rank(d):
        return [
            {"function": k, "seconds": round(v, 4), "percent": round(100 * v / total, 1)}
            for k, v in sorted(d.items(), key=lambda kv: -kv[1])[:top]
        ]

    if text_path is not None:
        text_path.parent.mkdir(parents=True, exist_ok=True)
        text_path.write_text(prof.output_text(unicode=False, color=False))
    return {
        "total_s": round(total, 4),
        "by_package": rank(pkg_t),
        "self": rank(self_t),
        "project": rank(proj_t),
        "project_inclusive": rank(proj_incl),
        "text": str(text_path.relative_to(ROOT)) if text_path is not None else None,
    }


# -- output ----------------------------------------------------------------------------
def write_json(name: str, data: dict, args) -> Path:
    """Write ``<results_dir>/<name>.json`` (or ``args.out``); records the end load too."""
    data.setdefault("machine", {})["loadavg_end"] = loadavg()
    data["quick"] = bool(getattr(args, "quick", False))
    p = Path(args.out) if getattr(args, "out", None) else results_dir(args) / f"{name}.json"
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(data, indent=1, default=_json_default))
    return p


def _json_default(o):
    try:
        import numpy as np

        if isinstance(o, np.generic):
            return o.item()
        if isinstance(o, np.ndarray):
            return o.tolist()
    except ImportError:
        pass
    return str(o)


def fmt(x: float, digits: int = 0) -> str:
    """``12,345`` style numbers (NaN/None as '-')."""
    if x is None or x != x:
        return "-"
    if abs(x) >= 100 or digits == 0:
        return f"{x:,.{digits}f}"
    return f"{x:.{digits}f}"


def table(headers: list[str], rows: list[list]) -> str:
    """A plain fixed-width table for the console."""
    cells = [[str(c) for c in r] for r in rows]
    w = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    lines = ["  ".join(h.rjust(w[i]) for i, h in enumerate(headers)), "  ".join("-" * x for x in w)]
    lines += ["  ".join(c.rjust(w[i]) for i, c in enumerate(r)) for r in cells]
    return "\n".join(lines)


def print_profile(prof: dict | None, what: str) -> None:
    if not prof:
        return
    print(f"\nprofile of {what} ({prof['total_s']:.2f} s sampled)")
    print(
        "  self time by package: " + ", ".join(f"{h['function']} {h['percent']:.0f}%" for h in prof["by_package"][:6])
    )
    print("  project functions, incl. the library calls below them:")
    for h in prof["project"][:8]:
        print(f"  {h['percent']:5.1f}%  {h['function']}")
