"""Team rewards computed from a World (one number per environment, shared by all UAVs).

- ``info_gain`` (default): the step change of ``log det`` of the position information,
  ``Y_pos = (P_pos)^-1`` (the inverse of the position block of the filter covariance).
  Summed over an episode it telescopes to the total information gathered, so it does not
  reward oscillating; it is negative on a step where prediction loses more than the scans add.
- ``fim_logdet``: ``log det J_N`` of the instantaneous position FIM at the UAVs' positions
  and the *estimated* target position: the paper's objective (docs/model.md §2).
- ``neg_position_variance``: minus ``trace P_pos`` of the fused estimate, in (10 m)^2: the
  filter's expected squared position error, so its sum over a window is minus the expected
  mean-square error that the benchmark's RMS headline takes the root of.
- ``neg_position_error``: minus the estimate's position error in km. It uses the true
  target, so it is for ablations only: a deployed team cannot compute it.

Penalties (off by default): ``separation_penalty`` for each UAV pair closer than
``min_separation``, ``keepout_penalty`` for each UAV inside ``keepout_radius`` of the true
target, ``arrival_penalty`` per UAV and km outside its arrival corridor (``rules.py``; a
training signal for the approach rule). Everything is multiplied by ``reward_scale``.

The rewards are the entries of :data:`REWARD_TABLE`: a new one is one ``REWARD_TABLE.register``
call (docs/contributing.md, "Adding a variant"); ``Scenario.reward`` accepts it at once. Each
entry reads one :class:`RewardContext` and its own parameter array (``variants.Param``
declarations; set as ``--set reward.<name>=...`` or ``Scenario.reward_params``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, types

from .models.information_filter import SCAN_MODEL_TYPE, ScanModel, position_logdet_one, scan_information
from .models.targets import MotionModel
from .rules import corridor_one
from .variants import VariantTable, function_caster


class RewardContext(NamedTuple):
    """What a reward entry may read about one env after a step (the record the kernel passes).

    ``x`` ``(n,)`` and ``P`` ``(n, n)``: the fused estimate and covariance (``pi``, ``pj`` the
    indices of its position); ``info_logdet``, ``prev_info_logdet``: ``log det`` of the position
    information after and before the step; ``uav`` ``(N, 2)``, ``heading`` ``(N,)``, ``speed``
    ``(N,)``: the UAVs after the step; ``actions`` ``(N, 2)``: the decision flown (turn and speed
    fractions); ``truth`` ``(6,)``: the true ``[x, vx, ax, y, vy, ay]``; ``truth_aux``: the true
    motion's own extra states (``targets.TruthContext``); ``z`` ``(N, 2)`` and ``detected``
    ``(N,)``: this step's scans; ``start_range`` ``(N,)``: each UAV's range at reset; ``time``
    [s] after the step and ``dt``; ``a = 1/sigma_r^2``, ``inv_st2 = 1/sigma_theta^2``: the scans'
    information weights; ``scan``: the filter's ``information_filter.ScanModel`` (the
    scenario's sensor entry: ``information_filter.scan_information(ctx.scan, k, r, c, s)`` is one
    scan's information). A reward that needs more adds a field here (and where the kernel builds
    the record, :func:`reward_one`'s caller); no other entry changes.
    """

    x: np.ndarray
    P: np.ndarray
    pi: int
    pj: int
    info_logdet: float
    prev_info_logdet: float
    uav: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    actions: np.ndarray
    truth: np.ndarray
    truth_aux: np.ndarray
    z: np.ndarray
    detected: np.ndarray
    start_range: np.ndarray
    time: float
    dt: float
    a: float
    inv_st2: float
    scan: ScanModel


_F1, _F2 = types.float64[::1], types.float64[:, ::1]
#: The record's numba type (field for field :class:`RewardContext`)
REWARD_CONTEXT_TYPE = types.NamedTuple(
    [_F1, _F2, types.int64, types.int64, types.float64, types.float64, _F2, _F1, _F1, _F2, _F1, _F1, _F2]
    + [types.boolean[::1], _F1, types.float64, types.float64, types.float64, types.float64, SCAN_MODEL_TYPE],
    RewardContext,
)
#: The numba signature of every reward entry: ``(ctx, params) -> float``, ``ctx`` a
#: :class:`RewardContext` and ``params`` ``(k,)`` the entry's parameter values (in the order of
#: its ``variants.Param`` declarations). It returns the step's reward before penalties and scale.
REWARD_SIGNATURE = types.float64(REWARD_CONTEXT_TYPE, _F1)

#: The team rewards: ``Scenario.reward`` names an entry (docs/contributing.md, "Adding a variant").
REWARD_TABLE = VariantTable("reward", "reward", REWARD_SIGNATURE)
_as_reward = function_caster(REWARD_SIGNATURE)


@REWARD_TABLE.register("info_gain", doc="step change of log det of the position information (default)", builtin=True)
def info_gain(ctx, params):
    """The step's gain in ``log det (P_pos)^-1``."""
    return ctx.info_logdet - ctx.prev_info_logdet


INFO_GAIN = REWARD_TABLE["info_gain"].code


@REWARD_TABLE.register(
    "fim_logdet", doc="log det of the team's position FIM at the estimated target (the paper's objective)", builtin=True
)
def fim_logdet(ctx, params):
    """``log det J_N`` of the instantaneous position FIM at the UAVs and the estimate (docs/model.md §2),
    each scan's information from the scenario's sensor entry."""
    x, uav = ctx.x, ctx.uav
    j00 = j01 = j11 = 0.0
    for k in range(uav.shape[0]):
        dx, dy = x[ctx.pi] - uav[k, 0], x[ctx.pj] - uav[k, 1]
        th = np.arctan2(dy, dx)
        i00, i01, i11 = scan_information(ctx.scan, k, np.hypot(dx, dy), np.cos(th), np.sin(th))
        j00 += i00
        j01 += i01
        j11 += i11
    return np.log(max(j00 * j11 - j01 * j01, 0.0))


@REWARD_TABLE.register(
    "neg_position_error", doc="minus the estimate's position error in km (uses the truth: ablations only)", builtin=True
)
def neg_position_error(ctx, params):
    """Minus the distance from the estimate to the true target, in km."""
    return -np.hypot(ctx.x[ctx.pi] - ctx.truth[0], ctx.x[ctx.pj] - ctx.truth[3]) / 1000.0


@REWARD_TABLE.register(
    "neg_position_variance",
    doc="minus the filter's position variance trace(P_pos), in (10 m)^2: the expected squared error",
    builtin=True,
)
def neg_position_variance(ctx, params):
    """Minus ``trace P_pos / (10 m)^2``: the filter's own expected squared position error.

    Summed over a window it is minus the window's expected mean-square error, the quantity the
    benchmark's RMS headline takes the root of, so it weighs a metre of error the same at every
    range (``info_gain`` weighs a *relative* change the same). It reads only the filter, so a
    deployed team can compute it.
    """
    P = ctx.P
    return -(P[ctx.pi, ctx.pi] + P[ctx.pj, ctx.pj]) / 100.0


def __getattr__(name):
    # REWARD_CODES is read from the table when asked for, so entries registered later appear in it
    if name == "REWARD_CODES":
        return REWARD_TABLE.codes
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@njit(cache=True, error_model="numpy")
def info_logdet_one(P, pi, pj):
    """``log det (P_pos)^-1`` of one covariance (``-log`` of the position block's determinant)."""
    return -position_logdet_one(P, pi, pj)


@njit(cache=True, error_model="numpy")
def _info_logdet_batch(P, pi, pj, out):
    for b in range(P.shape[0]):
        out[b] = info_logdet_one(P[b], pi, pj)


def position_information_logdet(P: np.ndarray, model: MotionModel) -> np.ndarray:
    """``log det (P_pos)^-1`` per env ``(B,)``: the position information of the estimate."""
    P = np.ascontiguousarray(P, dtype=np.float64)
    out = np.empty(len(P))
    i, j = model.pos_idx
    _info_logdet_batch(P, i, j, out)
    return out


@njit(cache=True, error_model="numpy")
def penalised_one(r, uav, truth, min_separation, separation_penalty, keepout_radius, keepout_penalty):
    """``r`` minus the rule penalties of one env: ``separation_penalty`` per UAV pair closer than
    ``min_separation``, then ``keepout_penalty`` per UAV inside ``keepout_radius`` of the true
    target (each off when its distance is 0)."""
    n = uav.shape[0]
    if min_separation > 0 and n > 1:
        close = 0
        for i in range(n):
            for j in range(i + 1, n):
                if np.hypot(uav[i, 0] - uav[j, 0], uav[i, 1] - uav[j, 1]) < min_separation:
                    close += 1
        r = r - separation_penalty * close
    if keepout_radius > 0:
        inside = 0
        for i in range(n):
            if np.hypot(uav[i, 0] - truth[0], uav[i, 1] - truth[3]) < keepout_radius:
                inside += 1
        r = r - keepout_penalty * inside
    return r


@njit(cache=True, error_model="numpy")
def arrival_penalised_one(r, uav, truth, start_range, time, c):
    """``r`` minus ``arrival_penalty`` per UAV and km outside its arrival corridor
    (``rules.corridor_one``) at ``time`` [s]: zero on the corridor's edge and growing with the
    distance beyond it, so a policy near the edge is not kicked by a step. Off unless both
    ``arrival_radius`` and ``arrival_penalty`` are positive."""
    if c.arrival_radius > 0 and c.arrival_penalty > 0:
        excess = 0.0
        for i in range(uav.shape[0]):
            lim = corridor_one(
                start_range[i], time, c.arrival_radius, c.arrival_slack, c.arrival_grace, c.arrival_closing, c.v_cruise
            )
            out = np.hypot(uav[i, 0] - truth[0], uav[i, 1] - truth[3]) - lim
            if out > 0:
                excess += out
        r = r - c.arrival_penalty * excess * 1e-3
    return r


@njit(cache=True, error_model="numpy")
def reward_one(addresses, code, params, ctx, c):
    """One env's team reward for the step just taken: entry ``code`` of :data:`REWARD_TABLE`
    (``addresses`` its ``REWARD_TABLE.addresses()``, ``params`` the entry's parameter array) on
    the :class:`RewardContext` ``ctx``, minus the penalties, times the scale.

    ``c``: the step constants (``world.StepConstants``: the penalties and ``reward_scale``).
    """
    if code == INFO_GAIN:  # the default called directly, so the compiler sees through the record
        r = info_gain(ctx, params)
    else:
        reward = _as_reward(addresses[code, 0], addresses[code, 1])
        r = reward(ctx, params)
    uav, truth = ctx.uav, ctx.truth
    r = penalised_one(r, uav, truth, c.min_separation, c.separation_penalty, c.keepout_radius, c.keepout_penalty)
    r = arrival_penalised_one(r, uav, truth, ctx.start_range, ctx.time, c)
    return c.reward_scale * r
