"""The settings listing (uavtrack_env.settings): complete, and its bounds are the ones enforced."""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest

from uavtrack_env import scenarios, settings
from uavtrack_env.models.sensors import MAX_UAVS

ROOT = Path(__file__).resolve().parents[1]
NAMES = [f.name for f in fields(scenarios.Scenario)]


def test_every_field_is_documented_and_nothing_else():
    assert set(scenarios.FIELD_DOCS) == set(NAMES)
    assert all(meaning for _, meaning in scenarios.FIELD_DOCS.values())


@pytest.mark.parametrize("name", [n for n in NAMES if scenarios.numeric_bounds(n)])
def test_listed_numeric_bounds_are_the_enforced_ones(name):
    lo, hi = scenarios.numeric_bounds(name)
    assert scenarios.field_bounds(name).startswith(f"[{lo:g}, {hi:g}]")
    for bad in (hi * 10 + 1, lo - abs(lo) - 1):
        with pytest.raises(ValueError, match=name):
            scenarios.get("paper-2uav", **{name: type(getattr(scenarios.get("paper-2uav"), name))(bad)})


@pytest.mark.parametrize(
    "name,refused,accepted",
    [
        ("n_uavs", [0, MAX_UAVS + 1], [1]),
        ("p_detect", [0.0, 1.5], [1.0, 0.01]),
        ("track_gate", [0.0, 1.01], [1.0]),
        ("track_nis_level", [0.4, 1.0], [0.5]),
        ("track_iterations", [0], [1]),
        ("track_init_index", [0.0, -1.0], [math.inf]),
        ("max_range", [0.0], [math.inf]),
    ],
)
def test_listed_bounds_in_words_are_the_enforced_ones(name, refused, accepted):
    text = scenarios.field_bounds(name)
    assert text != "any"
    for v in refused:
        with pytest.raises(ValueError, match=name):
            scenarios.get("paper-2uav", **{name: v})
    for v in accepted:
        assert getattr(scenarios.get("paper-2uav", **{name: v}), name) == v


def test_rows_show_preset_defaults_with_angles_in_degrees_too():
    rows = {r[0]: r for r in settings.field_rows("maneuver-3uav")}
    assert list(rows) == NAMES
    assert rows["n_uavs"][1] == "3" and rows["target_truth"][1] == "'maneuver'"
    assert rows["sigma_theta"][1] == "0.00174533 (0.1°)" and rows["sigma_theta"][2] == "rad"
    assert rows["omega_max"][1].endswith("(3°/s)") and rows["max_range"][1] == "inf"


def test_command_lists_fields_tables_and_policies():
    r = subprocess.run(
        [sys.executable, "-m", "uavtrack_env.settings", "--markdown", "--preset", "paper-4uav"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0].startswith("| field | default (paper-4uav) | unit | allowed | meaning |")
    first_table = lines[: lines.index("")]
    assert sum(line.startswith("| `") for line in first_table) == len(NAMES)
    assert "| `n_uavs` | 4 |" in r.stdout
    assert "reward: info_gain, fim_logdet" in r.stdout and "policies: feedback, rho, lgvf" in r.stdout
    assert "tasks: approach-2" in r.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "uavtrack_env.settings", "--preset", "nope"], cwd=ROOT, capture_output=True, text=True
    )
    assert bad.returncode == 2 and "'nope': not a preset" in bad.stderr


def test_entry_parameters_are_listed_with_their_bounds_and_entry():
    from uavtrack_env.rewards import REWARD_TABLE
    from uavtrack_env.variants import Param

    REWARD_TABLE.register(
        "listed_demo",
        lambda ctx, params: params[0],
        doc="a constant",
        params=(Param("level", 1.5, -2.0, 3.0, unit="m", help="the constant"),),
    )
    try:
        assert ("reward.level", "1.5", "m", "[-2, 3]", "[listed_demo] the constant") in settings.param_rows()
        text = settings.render("paper-2uav", markdown=True)
        assert "| entry parameter | default | unit | allowed | meaning |" in text
        assert "| `reward.level` | 1.5 | m | [-2, 3] | [listed_demo] the constant |" in text
        assert "reward.level" in settings.render("paper-2uav")
    finally:
        REWARD_TABLE.unregister("listed_demo")
