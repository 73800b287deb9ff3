"""Bootstrap intervals and paired comparisons (baselines.stats) against independent computations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

from baselines import stats


def _percentile_bootstrap(x, n=20_000, seed=0):
    """A plain-numpy percentile bootstrap of the mean: the textbook recipe, independent of scipy."""
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), size=(n, len(x)))].mean(axis=1)
    return np.percentile(means, [2.5, 97.5])


def test_mean_ci_matches_a_plain_percentile_bootstrap_and_the_t_interval():
    x = np.random.default_rng(3).normal(10.0, 2.0, size=60)  # near-symmetric: BCa ~ percentile ~ t
    e = stats.mean_ci(x)
    assert e.mean == pytest.approx(x.mean()) and e.n == 60 and e.lo < e.mean < e.hi
    lo, hi = _percentile_bootstrap(x)
    width = hi - lo
    assert e.lo == pytest.approx(lo, abs=0.1 * width) and e.hi == pytest.approx(hi, abs=0.1 * width)
    t = st.t.ppf(0.975, 59) * x.std(ddof=1) / math.sqrt(60)
    assert e.hi - e.lo == pytest.approx(2 * t, rel=0.1)
    assert stats.mean_ci(x) == e  # fixed resampling seed: identical on a rerun


def test_mean_ci_hand_cases():
    assert stats.mean_ci([4.0]) == stats.Estimate(4.0, 4.0, 4.0, 1)
    assert stats.mean_ci([2.0, 2.0, 2.0]) == stats.Estimate(2.0, 2.0, 2.0, 3)
    e = stats.mean_ci([1.0, np.nan, 3.0, 2.0])  # NaN dropped
    assert e.n == 3 and e.mean == 2.0 and 1.0 <= e.lo <= 2.0 <= e.hi <= 3.0
    assert math.isnan(stats.mean_ci([]).mean) and stats.mean_ci([]).fmt() == "–"
    assert stats.Estimate(1.5, 1.0, 2.25, 3).fmt("{:.1f}") == "1.5 [1.0, 2.2]"
    with pytest.raises(ValueError, match="level"):
        stats.mean_ci([1.0, 2.0], level=1.5)


def test_paired_by_hand_and_pairing_refusal():
    a, b = [1.0, 2.0, 3.0, 4.0], [2.0, 2.0, 5.0, 3.0]  # per-seed differences -1, 0, -2, +1
    p = stats.paired(a, b, seeds=[5, 6, 7, 8], reference_seeds=[5, 6, 7, 8])
    assert p.diff.mean == pytest.approx(-0.5) and p.p_improve == pytest.approx(0.5)
    assert not p.distinguishable  # the interval of (-1, 0, -2, 1) includes 0
    assert stats.paired(a, b, higher_better=True).p_improve == pytest.approx(0.25)
    with pytest.raises(ValueError, match="same seeds"):
        stats.paired(a, b, seeds=[5, 6, 7, 8], reference_seeds=[5, 6, 8, 7])
    with pytest.raises(ValueError, match="same seeds"):
        stats.paired(a, b, seeds=[5, 6, 7, 8])
    with pytest.raises(ValueError, match="one value per seed"):
        stats.paired(a, b[:3])


def test_pairing_separates_what_independent_means_cannot():
    """A 0.1 shift under seed noise of sd 1: paired sees it on 30 seeds, the two CIs overlap."""
    rng = np.random.default_rng(7)
    shared = rng.normal(0.0, 1.0, 30)
    ref = 8.0 + shared
    pol = ref - 0.1 + rng.normal(0.0, 0.02, 30)
    p = stats.paired(pol, ref)
    assert p.distinguishable and p.diff.hi < 0 and p.p_improve == 1.0
    a, b = stats.mean_ci(pol), stats.mean_ci(ref)
    assert a.hi > b.lo  # unpaired intervals overlap
