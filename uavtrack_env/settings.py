"""Every setting a user can change, with its unit, default, bounds and meaning.

    python -m uavtrack_env.settings                    # the Scenario fields (paper-2uav's defaults)
    python -m uavtrack_env.settings --preset maneuver-3uav
    python -m uavtrack_env.settings --markdown         # the same as a markdown table

Each field is a ``--set NAME=VALUE`` of the leaderboard, ``--override`` of training and a
keyword of ``parallel_env(...)``; below the fields come the parameters the variant tables'
entries declare (``--set reward.NAME=VALUE``, ``--set target_truth.NAME=VALUE``: they apply when
that entry is selected), the entries (truths, filter models, rewards), the registered policies
and the benchmark tasks, including those a ``--plugin`` module or an installed
``uavtrack.plugins`` entry point adds.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import fields

from . import plugins  # scenarios (compiled kernels) after parsing: --help stays instant


def _fmt(v) -> str:
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if isinstance(v, float):
        return f"{v:g}"
    return repr(v) if isinstance(v, str) else str(v)


def field_rows(preset: str = "paper-2uav") -> list[tuple[str, str, str, str, str]]:
    """``(name, default, unit, allowed, meaning)`` per Scenario field; defaults are ``preset``'s.

    Angles are radians; their default is also given in degrees.
    """
    from . import scenarios

    sc = scenarios.get(preset)
    rows = []
    for f in fields(sc):
        unit, meaning = scenarios.FIELD_DOCS[f.name]
        v = getattr(sc, f.name)
        default = _fmt(v)
        if unit.startswith("rad") and isinstance(v, float):
            default += f" ({math.degrees(v):g}°{'/s' if unit == 'rad/s' else ''})"
        rows.append((f.name, default, unit, scenarios.field_bounds(f.name), meaning))
    return rows


def param_rows() -> list[tuple[str, str, str, str, str]]:
    """``(field.name, default, unit, allowed, meaning)`` per parameter an entry of a variant table
    declares (``meaning`` starts with the entry's name in brackets)."""
    from . import scenarios

    return [row for table in scenarios.PARAM_TABLES for row in table.param_rows()]


def _table(head, rows, markdown: bool) -> list[str]:
    if markdown:
        return [
            "| " + " | ".join(head) + " |",
            "|" + "---|" * len(head),
            *("| " + " | ".join(f"`{r[0]}`" if i == 0 else r[i] for i in range(5)) + " |" for r in rows),
        ]
    w = [max(len(r[i]) for r in [head, *rows]) for i in range(4)]
    return ["  ".join(c.ljust(w[i]) for i, c in enumerate(r[:4])) + "  " + r[4] for r in [head, *rows]]


def registered() -> dict[str, list[str]]:
    """The names each table and registry accepts now (built-ins plus anything plugins added)."""
    from . import scenarios

    out = {
        "target_truth": list(scenarios.TRUTH_TABLE.names),
        "filter_model": list(scenarios.FILTER_TABLE.names),
        "reward": list(scenarios.REWARD_TABLE.names),
        "sensor": list(scenarios.SENSOR_TABLE.names),
        "presets": scenarios.names(),
    }
    try:  # the policies and tasks live a layer up; list them where that layer is installed
        from baselines import names as policy_names
        from baselines import tasks

        out["policies"] = list(policy_names()) + ["ppo:<model.zip>", "rllib:<checkpoint>", "module:Class"]
        out["tasks"] = tasks.names()
    except ImportError:
        pass
    return out


def render(preset: str = "paper-2uav", markdown: bool = False) -> str:
    """The listing as plain text or a markdown table."""
    lines = _table(("field", f"default ({preset})", "unit", "allowed", "meaning"), field_rows(preset), markdown)
    lines.append("")
    params = param_rows()
    if params:
        lines += _table(("entry parameter", "default", "unit", "allowed", "meaning"), params, markdown)
        lines.append("")
    for key, names in registered().items():
        lines.append(f"{key}: {', '.join(names)}")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Command line: print the listing."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="paper-2uav", help="whose defaults to show (default: %(default)s)")
    ap.add_argument("--markdown", action="store_true", help="print a markdown table")
    plugins.add_plugin_argument(ap)
    args = ap.parse_args(argv)
    from . import scenarios

    plugins.load_plugins(args.plugin)
    if args.preset not in scenarios.names():
        ap.error(f"--preset {args.preset!r}: not a preset; presets: {', '.join(scenarios.names())}")
    print(render(args.preset, args.markdown))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
