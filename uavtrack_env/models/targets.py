"""Target motion: the filter's models (CV, Singer) and the true motion (docs/model.md §1.2).

State ordering follows ``filterpy.common.Q_discrete_white_noise(order_by_dim=True)``:
``[x, vx, y, vy]`` for CV and ``[x, vx, ax, y, vy, ay]`` for Singer.

The *true* target is always kept as six numbers per env, ``[x, vx, ax, y, vy, ay]``
(acceleration zero for the CV truth), and projected onto the filter's ordering for
metrics with :func:`truth_in_model_order`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit, types

from ..variants import VariantTable, function_caster
from . import rng as _rng

if TYPE_CHECKING:
    from ..scenarios import Scenario


@dataclass(frozen=True)
class MotionModel:
    """A linear-Gaussian motion model ``x(k+1) = F x(k) + w``, ``w ~ N(0, Q)``.

    Attributes:
        name: ``"cv"`` or ``"singer"``.
        F, Q: ``(n, n)`` transition and process-noise matrices, two axes stacked.
        order: states per axis (2 for CV, 3 for Singer).
    """

    name: str
    F: np.ndarray
    Q: np.ndarray
    order: int

    @property
    def dim(self) -> int:
        """State dimension n."""
        return 2 * self.order

    @property
    def pos_idx(self) -> tuple[int, int]:
        """Indices of x and y in the state vector."""
        return (0, self.order)

    @property
    def vel_idx(self) -> tuple[int, int]:
        """Indices of vx and vy in the state vector."""
        return (1, self.order + 1)

    def power(self, m: int) -> MotionModel:
        """The same model over ``m`` steps: ``F^m`` and ``sum_j F^j Q F^jT``."""
        F_m = np.eye(self.dim)
        Q_m = np.zeros((self.dim, self.dim))
        for _ in range(m):
            Q_m = self.F @ Q_m @ self.F.T + self.Q
            F_m = self.F @ F_m
        return MotionModel(self.name, F_m, 0.5 * (Q_m + Q_m.T), self.order)


def _two_axes(block: np.ndarray) -> np.ndarray:
    k = block.shape[0]
    out = np.zeros((2 * k, 2 * k))
    out[:k, :k] = block
    out[k:, k:] = block
    return out


def cv_axis(dt: float, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis CV ``(F, Q)``; Q is the discrete white-noise acceleration model.

    ``Q = q [[dt^4/4, dt^3/2], [dt^3/2, dt^2]]``, filterpy's
    ``Q_discrete_white_noise(dim=2, dt=dt, var=q)``.
    """
    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**4 / 4.0, dt**3 / 2.0], [dt**3 / 2.0, dt**2]])
    return F, Q


def singer_axis(dt: float, alpha: float, sigma2: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis Singer ``(F, Q)`` (Singer 1970), states ``[p, v, a]``.

    ``Q = 2 alpha sigma2 q`` with the closed-form ``q_ij`` of docs/model.md §1.2.
    """
    if alpha <= 0:
        raise ValueError(f"Singer manoeuvre rate alpha must be > 0, got {alpha!r}")
    a, T = alpha, dt
    E = np.exp(-a * T)
    F = np.array(
        [
            [1.0, T, (a * T - 1.0 + E) / a**2],
            [0.0, 1.0, (1.0 - E) / a],
            [0.0, 0.0, E],
        ]
    )
    if a * T < 1.0:
        # The closed form cancels catastrophically for small alpha*T (q11 ~ T^5/20 is a
        # difference of O(1) terms over alpha^5, F[0, 2] ~ T^2/2 one over alpha^2):
        # sum the Taylor series instead.
        F[0, 2], F[1, 2], q = _singer_series(a * T, T)
        return F, 2.0 * a * sigma2 * q
    q11 = (1 - E**2 + 2 * a * T + 2 * a**3 * T**3 / 3 - 2 * a**2 * T**2 - 4 * a * T * E) / (2 * a**5)
    q12 = (E**2 + 1 - 2 * E + 2 * a * T * E - 2 * a * T + a**2 * T**2) / (2 * a**4)
    q13 = (1 - E**2 - 2 * a * T * E) / (2 * a**3)
    q22 = (4 * E - 3 - E**2 + 2 * a * T) / (2 * a**3)
    q23 = (E**2 + 1 - 2 * E) / (2 * a**2)
    q33 = (1 - E**2) / (2 * a)
    q = np.array([[q11, q12, q13], [q12, q22, q23], [q13, q23, q33]])
    return F, 2.0 * a * sigma2 * q


def _singer_series(x: float, T: float):
    """Singer ``F[0, 2]``, ``F[1, 2]`` and ``q_ij`` (docs/model.md §1.2) by Taylor series in ``x = alpha T``.

    For ``x < 1``. Each ``q_ij = T^k B(x) / (2 x^k)`` with ``B`` a combination of ``1, x^m,
    e^{-x}, e^{-2x}, x e^{-x}`` whose coefficients below ``x^k`` vanish; the series keeps
    the rest. Likewise ``F[0, 2] = T^2 (x - 1 + e^{-x}) / x^2``, ``F[1, 2] = T (1 - e^{-x}) / x``.
    """
    n = np.arange(1, 40)
    inv_fact = np.cumprod(1.0 / n)  # 1/n!
    e1 = (-1.0) ** n * inv_fact  # e^{-x}
    f02 = T**2 * np.sum(e1[1:] * x ** (n[1:] - 2))
    f12 = -T * np.sum(e1 * x ** (n - 1))
    e2 = (-2.0) ** n * inv_fact  # e^{-2x}
    xe = np.concatenate([[1.0], e1[:-1]])  # x e^{-x}
    coef = {  # (k, coefficients of x^n, n >= 1)
        "11": (5, -e2 - 4.0 * xe),
        "12": (4, e2 - 2.0 * e1 + 2.0 * xe),
        "13": (3, -e2 - 2.0 * xe),
        "22": (3, 4.0 * e1 - e2),
        "23": (2, e2 - 2.0 * e1),
        "33": (1, -e2),
    }
    v = {}
    for key, (k, c) in coef.items():
        m = n[k - 1 :] - k
        v[key] = 0.5 * T**k * np.sum(c[k - 1 :] * x**m)
    q = np.array([[v["11"], v["12"], v["13"]], [v["12"], v["22"], v["23"]], [v["13"], v["23"], v["33"]]])
    return f02, f12, q


def cv_model(dt: float, q: float) -> MotionModel:
    """Two-axis constant-velocity model, state ``[x, vx, y, vy]``."""
    F, Q = cv_axis(dt, q)
    return MotionModel("cv", _two_axes(F), _two_axes(Q), 2)


def singer_model(dt: float, alpha: float, sigma2: float) -> MotionModel:
    """Two-axis Singer model, state ``[x, vx, ax, y, vy, ay]``."""
    F, Q = singer_axis(dt, alpha, sigma2)
    return MotionModel("singer", _two_axes(F), _two_axes(Q), 3)


def psd_sqrt(Q: np.ndarray) -> np.ndarray:
    """A factor ``L`` with ``L L^T = Q`` for a PSD (possibly singular) ``Q``."""
    w, V = np.linalg.eigh(0.5 * (Q + Q.T))
    return V * np.sqrt(np.clip(w, 0.0, None))


def truth_in_model_order(truth: np.ndarray, model: MotionModel) -> np.ndarray:
    """Project ``(..., 6)`` true states ``[x, vx, ax, y, vy, ay]`` onto the model's ordering."""
    if model.order == 3:
        return truth
    return truth[..., [0, 1, 3, 4]]


#: Offset of the process-noise draws inside one step's block of random numbers.
NOISE_STREAM = _rng.TRUTH_STREAM


@njit(cache=True, error_model="numpy")
def scheduled_acceleration(schedule, t):
    """``(ax, ay)`` of a ``(t_start, t_end, ax, ay)`` schedule at time ``t`` (zero outside it)."""
    ax = ay = 0.0
    for row in range(schedule.shape[0]):
        if schedule[row, 0] <= t < schedule[row, 1]:
            ax += schedule[row, 2]
            ay += schedule[row, 3]
    return ax, ay


#: The numba signature of every true-motion entry: ``(F, L, schedule, dt, truth, t, key, counter,
#: out, z) -> None`` advances one env's true state ``truth`` ``(6,)`` (``[x, vx, ax, y, vy, ay]``)
#: from time ``t`` into ``out``. ``F``, ``L`` ``(k, k)`` and ``schedule`` ``(rows, 4)`` are what the
#: entry's builder returned; ``key``, ``counter`` the env's random stream at this step (draw with
#: ``rng.normal_into(key, counter + NOISE_STREAM, z)``: at most 16 draws); ``z`` ``(2 k,)`` scratch.
TRUTH_SIGNATURE = types.void(
    types.float64[:, ::1],
    types.float64[:, ::1],
    types.float64[:, ::1],
    types.float64,
    types.float64[::1],
    types.float64,
    types.uint64,
    types.uint64,
    types.float64[::1],
    types.float64[::1],
)


def _linear_gaussian_step(F, L, schedule, dt, truth, t, key, counter, out, z):
    # per axis x+ = F x + L w, w ~ N(0, I): the model's own process noise (F, L per axis, k x k)
    k = F.shape[0]
    _rng.normal_into(key, counter + np.uint64(NOISE_STREAM), z)
    for axis in range(2):
        base = 3 * axis
        for i in range(k):
            v = 0.0
            for j in range(k):
                v += F[i, j] * truth[base + j]
            w = 0.0
            for j in range(k):
                w += z[axis * k + j] * L[i, j]
            out[base + i] = v + w
        if k == 2:
            out[base + 2] = 0.0


def _scheduled_step(F, L, schedule, dt, truth, t, key, counter, out, z):
    # exact integration of the piecewise-constant scripted acceleration over [t, t + dt)
    ax, ay = scheduled_acceleration(schedule, t)
    nx, ny = scheduled_acceleration(schedule, t + dt)  # the state's acceleration at t + dt, as at reset
    out[0] = truth[0] + dt * truth[1] + 0.5 * dt * dt * ax
    out[1] = truth[1] + dt * ax
    out[2] = nx
    out[3] = truth[3] + dt * truth[4] + 0.5 * dt * dt * ay
    out[4] = truth[4] + dt * ay
    out[5] = ny


linear_gaussian_step = njit(TRUTH_SIGNATURE, cache=True, error_model="numpy")(_linear_gaussian_step)
scheduled_step = njit(TRUTH_SIGNATURE, cache=True, error_model="numpy")(_scheduled_step)
linear_gaussian_step.__doc__ = "True step of a linear-Gaussian model (CV, Singer): ``x+ = F x + L w`` per axis."
scheduled_step.__doc__ = "True step of a deterministic acceleration schedule, integrated exactly over the step."

_NO_SCHEDULE = np.zeros((0, 4))


def _cv_truth(dt, *, q, alpha, sigma2, schedule):
    F, Q = cv_axis(dt, q)
    return F, psd_sqrt(Q), _NO_SCHEDULE


def _singer_truth(dt, *, q, alpha, sigma2, schedule):
    F, Q = singer_axis(dt, alpha, sigma2)
    return F, psd_sqrt(Q), _NO_SCHEDULE


def _maneuver_truth(dt, *, q, alpha, sigma2, schedule):
    rows = np.asarray(schedule, dtype=np.float64).reshape(-1, 4)
    return np.zeros((3, 3)), np.zeros((3, 3)), rows


#: The true target motions: ``Scenario.target_truth`` names an entry. An entry's ``build(dt, *, q,
#: alpha, sigma2, schedule)`` (the scenario's ``q_cv``, ``singer_alpha``, ``singer_sigma2``,
#: ``maneuver_schedule``) returns ``(F, L, schedule)`` for its kernel (:data:`TRUTH_SIGNATURE`).
TRUTH_TABLE = VariantTable("true motion", "target_truth", TRUTH_SIGNATURE)
as_truth_step = function_caster(TRUTH_SIGNATURE)
TRUTH_TABLE.register(
    "cv", linear_gaussian_step, doc="constant velocity with white-noise acceleration", build=_cv_truth, builtin=True
)
TRUTH_TABLE.register(
    "singer",
    linear_gaussian_step,
    doc="Singer manoeuvring target (correlated acceleration)",
    build=_singer_truth,
    builtin=True,
)
TRUTH_TABLE.register(
    "maneuver",
    scheduled_step,
    doc="scripted piecewise-constant acceleration (the paper's manoeuvre)",
    build=_maneuver_truth,
    builtin=True,
)


def _cv_filter(dt, *, q, alpha, sigma2, schedule):
    return cv_model(dt, q)


def _singer_filter(dt, *, q, alpha, sigma2, schedule):
    return singer_model(dt, alpha, sigma2)


#: The filter's motion models: ``Scenario.filter_model`` names an entry, whose ``build(dt, *, q,
#: alpha, sigma2, schedule)`` returns a :class:`MotionModel` of order 2 (``[p, v]`` per axis) or 3
#: (``[p, v, a]``); the filter is generic over its ``F`` and ``Q``.
FILTER_TABLE = VariantTable("filter model", "filter_model")
FILTER_TABLE.register("cv", doc="constant velocity, state [x, vx, y, vy]", build=_cv_filter, builtin=True)
FILTER_TABLE.register("singer", doc="Singer, state [x, vx, ax, y, vy, ay]", build=_singer_filter, builtin=True)


def __getattr__(name):
    # read from the table when asked for, so entries registered later appear
    if name == "TRUTH_CODES":
        return TRUTH_TABLE.codes
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def motion_params(scenario: Scenario) -> dict:
    """The keyword arguments the motion tables' builders take, read from a scenario."""
    return dict(
        q=scenario.q_cv, alpha=scenario.singer_alpha, sigma2=scenario.singer_sigma2, schedule=scenario.maneuver_schedule
    )


def filter_model(scenario: Scenario) -> MotionModel:
    """The filter's motion model of a scenario (its ``filter_model`` entry, built)."""
    m = FILTER_TABLE[scenario.filter_model].build(scenario.dt, **motion_params(scenario))
    if not isinstance(m, MotionModel) or m.order not in (2, 3):
        raise ValueError(f"filter model {scenario.filter_model!r} must build a MotionModel of order 2 or 3, got {m!r}")
    return m


@njit(cache=True, error_model="numpy")
def _truth_step_batch(addresses, code, F, L, schedule, dt, truth, t, keys, counter, out):
    z = np.empty(2 * F.shape[0])
    step = as_truth_step(addresses[code, 0], addresses[code, 1])
    for b in range(truth.shape[0]):
        step(F, L, schedule, dt, truth[b], t[b], keys[b], counter[b], out[b], z)


class TrueMotion:
    """The true target motion, batched: an entry of :data:`TRUTH_TABLE` (``"cv"``, ``"singer"``,
    ``"maneuver"`` built in).

    ``cv`` and ``singer`` sample the model's own process noise (paper §5.1-5.2);
    ``maneuver`` is the deterministic acceleration schedule of paper §5.3, given as
    ``(t_start, t_end, ax, ay)`` rows, integrated exactly over each step.
    """

    STREAM = NOISE_STREAM

    def __init__(self, kind: str, dt: float, *, q: float = 0.0, alpha: float = 1.0, sigma2: float = 0.0, schedule=()):
        if kind not in TRUTH_TABLE:
            raise ValueError(f"unknown true target motion {kind!r}; use one of {TRUTH_TABLE.names}")
        self.kind, self.dt = kind, dt
        entry = TRUTH_TABLE[kind]
        F, L, sched = entry.build(dt, q=q, alpha=alpha, sigma2=sigma2, schedule=schedule)
        self.F_axis = np.ascontiguousarray(F, dtype=np.float64)
        self.L_axis = np.ascontiguousarray(L, dtype=np.float64)
        self.schedule = np.ascontiguousarray(np.asarray(sched, dtype=np.float64).reshape(-1, 4))
        k = self.F_axis.shape[0]
        if self.F_axis.shape != (k, k) or self.L_axis.shape != (k, k) or k not in (2, 3):
            raise ValueError(f"true motion {kind!r} must build 2x2 or 3x3 per-axis F and L, got {F.shape}, {L.shape}")
        self.order = k
        #: the entry's code and the table's entry points as this object was built (a snapshot)
        self.code, self.table = entry.code, TRUTH_TABLE.addresses()

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        """``(B, 2)`` scripted acceleration at times ``t`` (zero outside the schedule)."""
        return np.array([scheduled_acceleration(self.schedule, float(ti)) for ti in t]).reshape(-1, 2)

    def step(self, truth: np.ndarray, t: np.ndarray, keys: np.ndarray, counter: np.ndarray) -> np.ndarray:
        """Advance ``(B, 6)`` true states from times ``t`` by one step."""
        truth = np.ascontiguousarray(truth, dtype=np.float64)
        B = len(truth)
        out = np.empty_like(truth)
        _truth_step_batch(
            self.table.addresses,
            self.code,
            self.F_axis,
            self.L_axis,
            self.schedule,
            float(self.dt),
            truth,
            np.ascontiguousarray(np.broadcast_to(np.asarray(t, dtype=np.float64), (B,))),
            np.ascontiguousarray(keys, dtype=np.uint64),
            np.ascontiguousarray(np.broadcast_to(np.asarray(counter, dtype=np.uint64), (B,))),
            out,
        )
        return out
