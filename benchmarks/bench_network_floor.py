"""The floor under a lossy network's cost (issue 25): what a filter per UAV costs before it updates.

``bench_network.py`` measures the lossy step at about 4x the perfect one (4096 envs, N = 4)
against a goal of at most 2x. This asks whether any design that keeps a filter per UAV could
meet the goal: it times the lossy step of a copy of the package whose local filters only
predict (``decentralised._filter_step`` with the track-managed update replaced by a copy of the
prior; the fused filter, the links, the message buffers and the partner states unchanged).
Every per-UAV filter design, exact or approximate (the classical decentralised information
filter shares increments and so skips the receiver's linearisations, but still predicts each
UAV's own information state every step), does at least that much work, so its cost over the
perfect step is a lower bound on theirs. Both variants are timed in their own interpreter, each
against its own perfect step in alternating rounds; the copy lives in a temporary folder and is
compiled there (a minute or two), the checkout is untouched.

    python benchmarks/bench_network_floor.py [--quick] [--envs 4096]
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_network  # noqa: E402
import common  # noqa: E402

NAME = "network_floor"
ROOT = Path(__file__).resolve().parents[1]
CASES = {"perfect": bench_network.CASES["perfect"], "lossy": bench_network.CASES["lossy"]}
EXACT, FLOOR = "exact filters (the shipped step)", "local filters that only predict (the floor)"

#: the local filter's update in ``decentralised._filter_step``, and what the floor puts there
UPDATE = """    track_update_one(
        ns.dims, prior, scans, ns.sm, ns.tp, TrackState(f[3][i, s], f[4][i, s]), Estimate(x, P, Y), work.scratch
    )"""
PREDICT_ONLY = """    for a in range(x.shape[0]):  # the floor: the prediction is the posterior
        x[a] = prior.x[a]
        for c in range(x.shape[0]):
            P[a, c], Y[a, c] = prior.P[a, c], prior.Y[a, c]"""


def predict_only_copy(dest: Path) -> Path:
    """A copy of ``uavtrack_env`` under ``dest`` whose local filters only predict; returns ``dest``.

    Raises ``RuntimeError`` if the update it replaces is no longer in ``decentralised.py``
    (the kernel changed: update :data:`UPDATE`), rather than time an unpatched copy."""
    pkg = dest / "uavtrack_env"
    shutil.copytree(ROOT / "uavtrack_env", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    src = pkg / "models" / "decentralised.py"
    text = src.read_text()
    if text.count(UPDATE) != 1:
        raise RuntimeError(f"{src.name}: the local filter's update is not where this benchmark expects it")
    src.write_text(text.replace(UPDATE, PREDICT_ONLY))
    return dest


def child(envs: int, steps: int, rounds: int) -> dict:
    """In this interpreter: the perfect and the lossy step in alternating rounds (agent steps/s)."""
    rates = common.interleaved({n: bench_network.make_case(ov, envs, steps) for n, ov in CASES.items()}, rounds=rounds)
    import uavtrack_env

    return {"rates": rates, "package": str(Path(uavtrack_env.__file__).parent)}


def run_variant(path: Path | None, envs: int, steps: int, rounds: int) -> dict:
    """:func:`child` in a fresh interpreter importing the package from ``path`` (None: the checkout)."""
    root = path or ROOT
    here, pkg_root = str(Path(__file__).resolve().parent), str(root)
    # common puts the checkout first on sys.path when imported: the variant's root goes back in
    # front of it before anything imports the package
    code = (
        f"import json, sys; sys.path.insert(0, {here!r}); import bench_network_floor as b; "
        f"sys.path.insert(0, {pkg_root!r}); "
        f"print('RESULT ' + json.dumps(b.child({envs}, {steps}, {rounds}), default=str))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(f"the timing child failed ({out.returncode}):\n{out.stderr[-2000:]}")
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    res = json.loads(line[len("RESULT ") :])
    want = root / "uavtrack_env"
    if Path(res["package"]).resolve() != want.resolve():  # an installed copy shadowed the one asked for
        raise RuntimeError(f"the timing child imported {res['package']}, not {want}")
    return res


def main(argv=None) -> dict:
    """Time both variants, print the table and write ``results/network_floor.json``."""
    args, B = bench_network.parse_args(argv, __doc__.splitlines()[0])
    steps = 3 if args.quick else 15
    rounds = common.repeats(args, 8)
    with tempfile.TemporaryDirectory(prefix="uavtrack-floor-") as tmp:
        variants = {
            EXACT: run_variant(None, B, steps, rounds),
            FLOOR: run_variant(predict_only_copy(Path(tmp)), B, steps, rounds),
        }
    out = {"scenario": bench_network.SCENARIO, "num_envs": B, "steps_per_round": steps, "variants": {}}
    rows = []
    for name, res in variants.items():
        r = res["rates"]
        cost = common.ratio(r["perfect"], r["lossy"])  # the lossy step's time over the perfect one's
        out["variants"][name] = {"rates": r, "cost_x_perfect": cost}
        rows.append(
            [name, common.fmt(r["lossy"]["median"]), f"{cost['median']:.2f}x ({cost['min']:.2f}-{cost['max']:.2f})"]
        )
    floor = out["variants"][FLOOR]["cost_x_perfect"]["median"]
    out["goal_x_perfect"] = bench_network.GOAL_COST
    out["floor_below_goal"] = bool(floor <= bench_network.GOAL_COST)
    out["machine"] = common.machine_info()
    print(common.table(["lossy step (p_link 0.5)", "agent steps/s", "time x its perfect step"], rows))
    verdict = "below" if out["floor_below_goal"] else "above"
    print(f"the floor is {verdict} the goal of {bench_network.GOAL_COST:.0f}x the perfect step")
    common.write_json(NAME, out, args)
    return out


if __name__ == "__main__":
    main()
