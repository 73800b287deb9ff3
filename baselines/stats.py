"""Uncertainty of Monte Carlo means: bootstrap confidence intervals and paired comparisons.

Every policy runs the same seeds, so two policies are compared *paired*: per seed, the
difference of their per-episode values. Pairing removes the variance the seeds share (the
start, the target's path, the sensor noise), so a small real difference shows with far fewer
episodes than two independent means would need.

Intervals are percentile-bootstrap (BCa where it is defined) over seeds, with a fixed
resampling seed so that a table regenerates identically.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats as _st

#: Bootstrap resamples; 9999 puts the Monte Carlo error of a 95 % bound well below its width.
N_RESAMPLES = 9999
#: Resampling seed: the same data always give the same interval.
BOOT_SEED = 12345


@dataclass(frozen=True)
class Estimate:
    """A mean with its confidence interval: ``mean`` in ``[lo, hi]`` at ``level``; ``n`` values."""

    mean: float
    lo: float
    hi: float
    n: int
    level: float = 0.95

    def as_dict(self) -> dict:
        """Plain dict (JSON-friendly)."""
        return asdict(self)

    def fmt(self, spec: str = "{:.2f}") -> str:
        """``mean [lo, hi]`` with the given number format."""
        if not math.isfinite(self.mean):
            return "–"
        return f"{spec.format(self.mean)} [{spec.format(self.lo)}, {spec.format(self.hi)}]"


@dataclass(frozen=True)
class Paired:
    """A paired comparison of a policy against a reference on the same seeds.

    ``diff``: the mean per-seed difference (policy − reference) with its CI; ``p_improve``:
    the fraction of seeds where the policy is better (lower, or higher if ``higher_better``);
    ``distinguishable``: the CI excludes 0.
    """

    diff: Estimate
    p_improve: float
    higher_better: bool = False

    @property
    def distinguishable(self) -> bool:
        """True when the interval of the difference excludes zero."""
        return bool(self.diff.lo > 0 or self.diff.hi < 0)

    def as_dict(self) -> dict:
        """Plain dict (JSON-friendly)."""
        return {
            "diff": self.diff.as_dict(),
            "p_improve": self.p_improve,
            "higher_better": self.higher_better,
            "distinguishable": self.distinguishable,
        }


def _interval(x: np.ndarray, level: float, n_resamples: int, seed: int, method: str) -> tuple[float, float]:
    res = _st.bootstrap(
        (x,),
        np.mean,
        confidence_level=level,
        n_resamples=n_resamples,
        method=method,
        random_state=np.random.default_rng(seed),
        vectorized=True,
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def mean_ci(values, level: float = 0.95, n_resamples: int = N_RESAMPLES, seed: int = BOOT_SEED) -> Estimate:
    """Mean of ``values`` with a bootstrap confidence interval (NaNs dropped).

    One value gives a zero-width interval at that value; no values give NaN. Constant values
    give a zero-width interval (the bootstrap distribution is degenerate).
    """
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[~np.isnan(x)]
    n = len(x)
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0, level)
    m = float(x.mean())
    if n == 1 or np.ptp(x) == 0.0:
        return Estimate(m, m, m, n, level)
    lo, hi = _interval(x, level, n_resamples, seed, "BCa")
    if not (math.isfinite(lo) and math.isfinite(hi)):  # BCa undefined (e.g. a tiny sample): percentile
        lo, hi = _interval(x, level, n_resamples, seed, "percentile")
    return Estimate(m, min(lo, m), max(hi, m), n, level)


def paired(
    values, reference, seeds=None, reference_seeds=None, higher_better: bool = False, level: float = 0.95
) -> Paired:
    """Paired comparison of per-seed ``values`` against ``reference`` (same seeds, same order).

    Pass ``seeds`` and ``reference_seeds`` to have the pairing checked: a comparison on
    different seeds is not paired, and raises ``ValueError``.
    """
    a = np.asarray(values, dtype=np.float64).ravel()
    b = np.asarray(reference, dtype=np.float64).ravel()
    if seeds is not None or reference_seeds is not None:
        if seeds is None or reference_seeds is None or list(seeds) != list(reference_seeds):
            raise ValueError("paired comparison needs the same seeds in the same order for both policies")
    if a.shape != b.shape:
        raise ValueError(f"paired comparison needs one value per seed for both, got {a.shape} and {b.shape}")
    d = a - b
    ok = ~np.isnan(d)
    better = (d[ok] > 0) if higher_better else (d[ok] < 0)
    p = float(better.mean()) if ok.any() else math.nan
    return Paired(mean_ci(d[ok], level=level), p, higher_better)
