"""Ranking one leaderboard table (``baselines.ranking``) and its rank marks (``baselines.tables``):
ties by paired intervals, violators unranked, pairs on the seeds both policies ran."""

from __future__ import annotations

import numpy as np
import pytest

from baselines import ranking, tables


def test_ties_share_a_rank_and_violators_are_unranked():
    rng = np.random.default_rng(0)
    seeds = list(range(40))
    base = 8.0 + rng.normal(0, 1.0, 40)
    per_seed = {
        "a": (seeds, base),
        "b": (seeds, base + rng.normal(0, 0.05, 40)),  # a ~ b: not distinguishable
        "c": (seeds, base + 2.0),
        "d": (seeds, base + 2.0 + 0.5 + rng.normal(0, 0.01, 40)),
        "v": (seeds, base - 3.0),
    }
    r = ranking.rank_policies(per_seed, {"v": 4})
    assert r["v"] == {"rank": None, "tied": False, "excluded": True, "order": 4}
    first, second = sorted(["a", "b"], key=lambda p: per_seed[p][1].mean())
    assert r[first]["rank"] == 1 and r[second] == {"rank": 1, "tied": True, "excluded": False, "order": 1}
    assert r["c"]["rank"] == 3 and not r["c"]["tied"] and r["d"]["rank"] == 4
    allowed = ranking.rank_policies(per_seed, {"v": 4}, allow_violations=True)
    assert allowed["v"]["rank"] == 1 and not allowed["v"]["excluded"]
    assert tables.rank_text({"rank": 1, "tied": True}) == "=1" and tables.rank_text({"excluded": True}) == "✗"


def test_pairs_on_the_seeds_both_ran():
    per_seed = {"a": ([1, 2, 3], np.array([1.0, 2.0, 3.0])), "b": ([3, 2, 9], np.array([4.0, 2.5, 0.0]))}
    d = ranking.compare(per_seed, "a", "b")  # seeds 2 and 3: differences -0.5 and -1
    assert d.diff.mean == pytest.approx(-0.75) and d.diff.n == 2 and d.p_improve == 1.0
