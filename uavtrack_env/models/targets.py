"""Target motion: the filter's models (CV, Singer) and the true motion (docs/model.md §1.2).

State ordering follows ``filterpy.common.Q_discrete_white_noise(order_by_dim=True)``:
``[x, vx, y, vy]`` for CV and ``[x, vx, ax, y, vy, ay]`` for Singer.

The *true* target is always kept as six numbers per env, ``[x, vx, ax, y, vy, ay]``
(acceleration zero for the CV truth), and projected onto the filter's ordering for
metrics with :func:`truth_in_model_order`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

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


class TruthContext(NamedTuple):
    """What a true-motion entry may read about one env at a step (the record the kernel passes).

    ``F``, ``L`` ``(k, k)`` and ``schedule`` ``(rows, 4)``: what the entry's builder returned;
    ``dt`` [s]; ``truth`` ``(6,)``: the true ``[x, vx, ax, y, vy, ay]`` at time ``t`` [s];
    ``aux``: the entry's own extra states (``aux_states`` of them, see :data:`TRUTH_TABLE`);
    ``uav`` ``(N, 2)``: the UAVs' positions after their move this step (an evasive target reads
    them); ``key``, ``counter``: the env's random stream at this step (draw with
    ``rng.normal_into(key, counter + NOISE_STREAM, z)``: at most 16 draws); ``z``: scratch of
    the entry's ``noise_draws`` entries. A motion that needs more adds a field here (and where
    the kernel builds the record); no other entry changes.
    """

    F: np.ndarray
    L: np.ndarray
    schedule: np.ndarray
    dt: float
    truth: np.ndarray
    aux: np.ndarray
    t: float
    uav: np.ndarray
    key: np.uint64
    counter: np.uint64
    z: np.ndarray


_F1, _F2 = types.float64[::1], types.float64[:, ::1]
#: The record's numba type (field for field :class:`TruthContext`)
TRUTH_CONTEXT_TYPE = types.NamedTuple(
    [_F2, _F2, _F2, types.float64, _F1, _F1, types.float64, _F2, types.uint64, types.uint64, _F1], TruthContext
)
#: The numba signature of every true-motion entry: ``(ctx, params, out, aux_out) -> None``
#: advances one env's true state from ``ctx.t`` by ``ctx.dt``: the kinematic state into ``out``
#: ``(6,)`` and the entry's own states into ``aux_out`` (``aux_states`` entries). ``params``: the
#: entry's parameter values, in the order of its ``variants.Param`` declarations.
TRUTH_SIGNATURE = types.void(TRUTH_CONTEXT_TYPE, _F1, _F1, _F1)


def _linear_gaussian_step(ctx, params, out, aux_out):
    # per axis x+ = F x + L w, w ~ N(0, I): the model's own process noise (F, L per axis, k x k)
    F, L, truth, z = ctx.F, ctx.L, ctx.truth, ctx.z
    k = F.shape[0]
    _rng.normal_into(ctx.key, ctx.counter + np.uint64(NOISE_STREAM), z)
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


def _scheduled_step(ctx, params, out, aux_out):
    # exact integration of the piecewise-constant scripted acceleration over [t, t + dt)
    truth, dt = ctx.truth, ctx.dt
    ax, ay = scheduled_acceleration(ctx.schedule, ctx.t)
    nx, ny = scheduled_acceleration(ctx.schedule, ctx.t + dt)  # the state's acceleration at t + dt, as at reset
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


def _cv_truth(dt, *, q, alpha, sigma2, schedule, params):
    F, Q = cv_axis(dt, q)
    return F, psd_sqrt(Q), _NO_SCHEDULE


def _singer_truth(dt, *, q, alpha, sigma2, schedule, params):
    F, Q = singer_axis(dt, alpha, sigma2)
    return F, psd_sqrt(Q), _NO_SCHEDULE


def _maneuver_truth(dt, *, q, alpha, sigma2, schedule, params):
    rows = np.asarray(schedule, dtype=np.float64).reshape(-1, 4)
    return np.zeros((3, 3)), np.zeros((3, 3)), rows


def _no_matrices(dt, *, q, alpha, sigma2, schedule, params):
    # an entry without a builder: it reads its parameters and context, no matrices
    return np.zeros((2, 2)), np.zeros((2, 2)), _NO_SCHEDULE


def _maneuver_init(truth, aux, *, motion, keys):
    # the state at reset carries the schedule's acceleration at t = 0, as every later step's does
    acc = motion.acceleration(np.zeros(len(truth)))
    truth[:, 2], truth[:, 5] = acc[:, 0], acc[:, 1]


#: The true target motions: ``Scenario.target_truth`` names an entry. An entry gives its kernel
#: (:data:`TRUTH_SIGNATURE`), its parameters (``params=``, ``variants.Param``; set as
#: ``target_truth.<name>``) and the options below; its ``build(dt, *, q, alpha, sigma2, schedule,
#: params)`` (the scenario's ``q_cv``, ``singer_alpha``, ``singer_sigma2``, ``maneuver_schedule``
#: and the entry's parameter array) returns ``(F, L, schedule)`` for the record (no builder: 2x2
#: zeros and no schedule). Options: ``init(truth, aux, *, motion, keys)``, the initial-state hook,
#: edits the ``(B, 6)`` states a reset starts from the scenario (position, velocity, zero
#: acceleration) and the ``(B, aux_states)`` extra states (zeros) in place (``motion``: the
#: :class:`TrueMotion`; ``keys``: the envs' stream keys, for a random start through ``rng``);
#: ``aux_states``: how many extra states the entry keeps per env (``World.truth_aux``);
#: ``noise_draws``: the size of the record's ``z`` (default twice the builder's ``k``).
TRUTH_TABLE = VariantTable(
    "true motion", "target_truth", TRUTH_SIGNATURE, options={"init": None, "aux_states": 0, "noise_draws": None}
)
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
#: the entries whose step is :func:`linear_gaussian_step`: the kernel calls it directly
LINEAR_TRUTHS = (TRUTH_TABLE["cv"].code, TRUTH_TABLE["singer"].code)
TRUTH_TABLE.register(
    "maneuver",
    scheduled_step,
    doc="scripted piecewise-constant acceleration (the paper's manoeuvre)",
    build=_maneuver_truth,
    builtin=True,
    init=_maneuver_init,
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
    """The keyword arguments the motion tables' builders share, read from a scenario (a true
    motion's builder gets its parameter array besides, ``params``)."""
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
def _truth_step_batch(addresses, code, params, batch, out, aux_out):
    # batch: a TruthContext whose per-env fields (truth, aux, t, uav, key, counter) hold (B, ...)
    # arrays and whose z is the scratch; each env's rows go to the entry as its own record
    step = as_truth_step(addresses[code, 0], addresses[code, 1])
    for b in range(batch.truth.shape[0]):
        ctx = TruthContext(
            batch.F, batch.L, batch.schedule, batch.dt, batch.truth[b], batch.aux[b], batch.t[b], batch.uav[b],
            batch.key[b], batch.counter[b], batch.z,
        )  # fmt: skip
        step(ctx, params, out[b], aux_out[b])


class TrueMotion:
    """The true target motion, batched: an entry of :data:`TRUTH_TABLE` (``"cv"``, ``"singer"``,
    ``"maneuver"`` built in).

    ``cv`` and ``singer`` sample the model's own process noise (paper §5.1-5.2);
    ``maneuver`` is the deterministic acceleration schedule of paper §5.3, given as
    ``(t_start, t_end, ax, ay)`` rows, integrated exactly over each step. ``params``: the
    entry's parameter values by name (validated; unset ones take their defaults).
    """

    STREAM = NOISE_STREAM

    def __init__(
        self,
        kind: str,
        dt: float,
        *,
        q: float = 0.0,
        alpha: float = 1.0,
        sigma2: float = 0.0,
        schedule=(),
        params: dict | None = None,
    ):
        if kind not in TRUTH_TABLE:
            raise ValueError(f"unknown true target motion {kind!r}; use one of {TRUTH_TABLE.names}")
        self.kind, self.dt = kind, dt
        entry = TRUTH_TABLE[kind]
        #: the entry's parameter array, as its kernel reads it
        self.params = entry.param_values(params, TRUTH_TABLE.field)
        build = entry.build or _no_matrices
        F, L, sched = build(dt, q=q, alpha=alpha, sigma2=sigma2, schedule=schedule, params=self.params.copy())
        self.F_axis = np.ascontiguousarray(F, dtype=np.float64)
        self.L_axis = np.ascontiguousarray(L, dtype=np.float64)
        self.schedule = np.ascontiguousarray(np.asarray(sched, dtype=np.float64).reshape(-1, 4))
        k = self.F_axis.shape[0]
        if self.F_axis.shape != (k, k) or self.L_axis.shape != (k, k) or k not in (2, 3):
            raise ValueError(f"true motion {kind!r} must build 2x2 or 3x3 per-axis F and L, got {F.shape}, {L.shape}")
        self.order = k
        opts = entry.options
        #: extra states per env the entry keeps (``World.truth_aux``) and the size of its scratch ``z``
        self.aux_states = _count(opts["aux_states"], f"true motion {kind!r}: aux_states", 0, 1 << 16)
        draws = 2 * k if opts["noise_draws"] is None else opts["noise_draws"]
        self.noise_draws = _count(draws, f"true motion {kind!r}: noise_draws", 0, _rng.STREAMS["truth"][1])
        self._init = opts["init"]
        #: the entry's code and the table's entry points as this object was built (a snapshot)
        self.code, self.table = entry.code, TRUTH_TABLE.addresses()

    def acceleration(self, t: np.ndarray) -> np.ndarray:
        """``(B, 2)`` scripted acceleration at times ``t`` (zero outside the schedule)."""
        return np.array([scheduled_acceleration(self.schedule, float(ti)) for ti in t]).reshape(-1, 2)

    def initial_state(self, truth: np.ndarray, keys: np.ndarray) -> np.ndarray:
        """Apply the entry's initial-state hook to the ``(B, 6)`` reset states ``truth`` (in place)
        and return the ``(B, aux_states)`` extra states it starts (zeros without a hook)."""
        aux = np.zeros((len(truth), self.aux_states))
        if self._init is not None:
            self._init(truth, aux, motion=self, keys=keys)
        if not (np.isfinite(truth).all() and np.isfinite(aux).all()):
            raise ValueError(f"true motion {self.kind!r}: its initial-state hook left non-finite states")
        return aux

    def step(
        self,
        truth: np.ndarray,
        t: np.ndarray,
        keys: np.ndarray,
        counter: np.ndarray,
        aux: np.ndarray | None = None,
        uav: np.ndarray | None = None,
    ) -> np.ndarray:
        """Advance ``(B, 6)`` true states from times ``t`` by one step; ``aux`` ``(B, aux_states)``
        (zeros if None) is advanced in place; ``uav`` ``(B, N, 2)`` the UAVs the record shows
        (none if None)."""
        truth = np.ascontiguousarray(truth, dtype=np.float64)
        B = len(truth)
        out = np.empty_like(truth)
        if aux is None:
            aux = np.zeros((B, self.aux_states))
        if aux.shape != (B, self.aux_states) or aux.dtype != np.float64 or not aux.flags.c_contiguous:
            raise ValueError(f"aux must be a C-contiguous float64 array of shape {(B, self.aux_states)}")
        uav = np.zeros((B, 0, 2)) if uav is None else np.ascontiguousarray(uav, dtype=np.float64)
        aux_out = np.empty_like(aux)
        batch = TruthContext(
            F=self.F_axis,
            L=self.L_axis,
            schedule=self.schedule,
            dt=float(self.dt),
            truth=truth,
            aux=aux,
            t=np.ascontiguousarray(np.broadcast_to(np.asarray(t, dtype=np.float64), (B,))),
            uav=uav,
            key=np.ascontiguousarray(keys, dtype=np.uint64),
            counter=np.ascontiguousarray(np.broadcast_to(np.asarray(counter, dtype=np.uint64), (B,))),
            z=np.empty(self.noise_draws),
        )
        _truth_step_batch(self.table.addresses, self.code, self.params, batch, out, aux_out)
        aux[...] = aux_out
        return out


def _count(v, what: str, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ValueError(f"{what}={v!r} must be an integer in [{lo}, {hi}]")
    return int(v)
