"""Feedback guidance for the approaching stage (docs/model.md §3.1, paper §4).

Notation (all from the *estimated* target): ``φ_i`` bearing of UAV i seen from the target,
``θ_i = φ_i + π`` its line of sight, ``r_i`` its range. A heading ``ψ_i = θ_i + β_i`` gives

    ṙ_i = -v_i cos β_i,        φ̇_i = -v_i sin β_i / r_i        (target at rest)

so a UAV closes in while ``|β_i| < π/2`` and the sign of ``β_i`` moves its bearing.

Every law here has one shape. It defines errors ``e = c - A φ`` (locally linear in the
bearings: signed, wrapped angle differences) whose zero is the optimal geometry of docs/model.md §2,
hands each UAV the combination ``x = Aᵀ e`` and steers ``β_i = -clip(k_i x_i, ±β_max)``.
Then, for ``V = |e|²/2``,

    V̇ = -eᵀ A φ̇ = -Σ_i x_i v_i sin(clip(k_i x_i, ±β_max)) / r_i  <= 0

whenever ``0 < β_max < π`` (each term has the sign of ``x_i²``), with equality only at
``x = 0``, i.e. ``e = 0`` when A has full row rank. For two UAVs ``x = s (-e, e)`` and this is
the paper's Eq. (21) and its Theorem 2; ``k_i |x_i| < π/2`` gives ``|β_i| < π/2``, so the
ranges shrink (Theorem 1).

The paper's equations (26)-(29) were lost in extraction; the 3- and 4-UAV laws below are
restorations in this form from the text with the same Lyapunov argument (docs/model.md §3.1):
three UAVs in two stages, switching once δ13 is within ``stage_tol`` (5°) of π/2, with UAV 2
paced in stage 1 so that it does not reach the target before UAVs 1 and 3 have spread; four
UAVs as two merging groups (1, 3) and (2, 4) whose mid-bearings open to 90°. UAV numbering
is the paper's (UAV 1 = index 0).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, vectorize

from uavtrack_env.models.fim import bearing_from_target_scalar, optimal_bearings
from uavtrack_env.models.kinematics import clip_scalar, wrap_angle, wrap_scalar
from uavtrack_env.team import TeamPicture

from .lgvf import heading_scalar
from .policy import Policy

HALF_PI = 0.5 * np.pi

#: The paper's gains (docs/model.md §3.1) by number of UAVs.
PAPER_GAINS = {2: (1.5, 1.5), 3: (1.6, 1.58, 1.6), 4: (1.6, 1.6, 1.6, 1.6)}
#: Gain of the general-N law **(chosen)**: the paper's 2-UAV gain.
GENERAL_GAIN = 1.5
#: Default heading-offset limit **(chosen)** 0.8 π = 144°: equal to the paper's largest
#: unclipped command (k = 1.6 at |e| = π/2), so the paper laws run unclipped, and below π,
#: which keeps V̇ <= 0.
BETA_MAX = 0.8 * np.pi

# Each law is written once, as a compiled scalar function. The batched public functions
# loop it over envs and FeedbackGuidance.guidance runs it inside one kernel per decision:
# at B = 1 the cost of a decision is call overhead, which a kernel pays once.


@njit(cache=True)
def _sign(a):
    # sign() with ties broken to +1: UAVs on the same bearing must still separate
    return 1.0 if a >= 0.0 else -1.0


@njit(cache=True)
def _bearing_range(dx, dy):
    # bearing from the target and range of the offset (dx, dy) = p_i - p̂_t; the bearing is the
    # one formula (models.fim), with the target at the origin (x - 0.0 is exactly x)
    return bearing_from_target_scalar(dx, dy, 0.0, 0.0), math.hypot(dx, dy)


@njit(cache=True)
def _law_two(p0, p1):
    # Eq. (21): (e, x_1, x_2)
    d = wrap_scalar(p1 - p0)
    s = _sign(d)
    e = HALF_PI - s * d
    return e, -s * e, s * e


@njit(cache=True)
def _law_three(p0, p1, p2, stage2, aim):
    # Eqs. (26)-(27): (e_1, e_2, x_1, x_2, x_3); stage 1 pads e with a zero
    w13 = wrap_scalar(p2 - p0)
    s = _sign(w13)
    if stage2:
        e12 = np.pi / 3 - s * wrap_scalar(p1 - p0)
        e23 = np.pi / 3 - s * wrap_scalar(p2 - p1)
        return e12, e23, s * -e12, s * (e12 - e23), s * e23
    e1 = aim - s * w13
    return e1, 0.0, -s * e1, 0.0, s * e1


@njit(cache=True)
def _law_four(p0, p1, p2, p3):
    # Eq. (29): (e_A, e_B, e_g, x_1, ..., x_4)
    dA = wrap_scalar(p2 - p0)
    dB = wrap_scalar(p3 - p1)
    cA, cB = p0 + 0.5 * dA, p1 + 0.5 * dB
    g = wrap_scalar(cB - cA)
    s = _sign(g)
    eA, eB, eg = -dA, -dB, HALF_PI - s * g
    h = 0.5 * s * eg
    return eA, eB, eg, -eA - h, -eB + h, eA - h, eB + h


@njit(cache=True, inline="always")
def _pace_middle(phi, r, beta, p):
    # 3-UAV stage 1: UAV 2's (heading offset, speed) so that its range tracks the outer UAVs', from
    # the bearings phi, ranges r and the law's offsets beta (3,) and p, a GuideParams (its speeds
    # and pace_gain). Inlined: a call would count references to the arrays and p's gains.
    want = p.v_cruise * 0.5 * (math.cos(beta[0]) + math.cos(beta[2])) - p.pace_gain * (0.5 * (r[0] + r[2]) - r[1])
    if want >= p.v_min:
        return 0.0, min(want, p.v_max)
    mid = phi[0] + 0.5 * wrap_scalar(phi[2] - phi[0])
    return -_sign(wrap_scalar(mid - phi[1])) * math.acos(max(want / p.v_min, -1.0)), p.v_min


@njit(cache=True)
def _paper_law(p, stage2, e, x, aim):
    # the paper's law for len(p) = 2, 3, 4 UAVs into e and x
    N = p.shape[0]
    if N == 2:
        e[0], x[0], x[1] = _law_two(p[0], p[1])
    elif N == 3:
        e[0], e[1], x[0], x[1], x[2] = _law_three(p[0], p[1], p[2], stage2, aim)
    else:
        e[0], e[1], e[2], x[0], x[1], x[2], x[3] = _law_four(p[0], p[1], p[2], p[3])


@njit(cache=True)
def _paper_rows(phi, stage2, aim):
    N = phi.shape[1]
    e = np.empty((phi.shape[0], N - 1))
    x = np.empty(phi.shape)
    for m in range(phi.shape[0]):
        _paper_law(phi[m], stage2[m], e[m], x[m], aim)
    return e, x


@njit(cache=True)
def _bearing_rows(d):
    phi, rho = np.empty(d.shape[0]), np.empty(d.shape[0])
    for m in range(d.shape[0]):
        phi[m], rho[m] = _bearing_range(d[m, 0], d[m, 1])
    return phi, rho


def _offset(kx, beta_max):
    # -clip(k x, ±β_max); clip_scalar lets NaN through, as np.clip does
    return -clip_scalar(kx, -beta_max, beta_max)


def _stage2_now(p0, p2, threshold):
    # the 3-UAV switch: δ13 >= π/2 - stage_tol
    return abs(wrap_scalar(p2 - p0)) >= threshold


def _latch(held, now, fresh):
    # a latch lives for one episode: at time 0 it starts afresh
    return now if fresh else (held or now)


# scalar forms for the kernel, elementwise ones for the public numpy functions
_offset_nb = njit(cache=True)(_offset)
_offset_uf = vectorize(["float64(float64, float64)"], cache=True)(_offset)
_stage2_now_nb = njit(cache=True)(_stage2_now)
_stage2_now_uf = vectorize(["boolean(float64, float64, float64)"], cache=True)(_stage2_now)
_latch_nb = njit(cache=True)(_latch)
_latch_uf = vectorize(["boolean(boolean, boolean, boolean)"], cache=True)(_latch)


def _rows(phi, N: int) -> np.ndarray:
    phi = np.asarray(phi, dtype=np.float64)
    if phi.ndim == 0 or phi.shape[-1] != N:
        raise ValueError(f"this law takes the bearings of {N} UAVs, shape (..., {N}); got shape {phi.shape}")
    return phi.reshape(-1, N)


def _paper_errors(phi, N: int, stage2=False, aim: float = HALF_PI) -> tuple[np.ndarray, np.ndarray]:
    rows = _rows(phi, N)
    lead = np.shape(phi)[:-1]
    st = np.broadcast_to(np.asarray(stage2, dtype=bool), lead).reshape(-1)
    e, x = _paper_rows(rows, st, float(aim))
    return e.reshape(lead + (e.shape[-1],)), x.reshape(lead + (N,))


def bearings_and_ranges(uav_xy, target_xy) -> tuple[np.ndarray, np.ndarray]:
    """Bearings ``φ_i`` of the UAVs from the target and ranges ``r_i``, each ``(B, N)`` (docs/model.md §3)."""
    d = np.asarray(uav_xy, dtype=np.float64)[..., :2] - np.asarray(target_xy, dtype=np.float64)[..., None, :]
    phi, rho = _bearing_rows(d.reshape(-1, 2))
    return phi.reshape(d.shape[:-1]), rho.reshape(d.shape[:-1])


def errors_two(phi) -> tuple[np.ndarray, np.ndarray]:
    """Two UAVs, Eq. (21) (docs/model.md §3.1): ``e = π/2 - δ12`` ``(B, 1)`` and ``x = s (-e, e)`` ``(B, 2)``.

    ``s = sign(wrap(φ_2 - φ_1))``, so ``β = -k x`` is ``ψ_1 = θ_1 + s k_1 e``,
    ``ψ_2 = θ_2 - s k_2 e``.
    """
    return _paper_errors(phi, 2)


def errors_three(phi, stage2, aim: float = HALF_PI) -> tuple[np.ndarray, np.ndarray]:
    """Three UAVs, two stages, Eqs. (26)-(27) (docs/model.md §3.1); ``stage2`` ``(B,)`` bool.

    Stage 1: the 2-UAV law on UAVs 1 and 3, ``e = aim - δ13`` (``aim`` = π/2 by default),
    UAV 2 flies at the target (``x_2 = 0``; :class:`FeedbackGuidance` paces its speed).
    Stage 2 (once δ13 reached the switch): ``e = (π/3 - δ12, π/3 - δ23)`` with signed
    separations along ``s = sign(wrap(φ_3 - φ_1))``, ``x = s (-e12, e12 - e23, e23)``: UAVs 1
    and 3 open their gaps to UAV 2 and UAV 2 steers by ``δ23 - δ12``, i.e. toward the
    bisector of 1 and 3. The zero is δ12 = δ23 = π/3, δ13 = 2π/3. Returns ``e`` ``(B, 2)``
    (stage 1 pads a zero) and ``x`` ``(B, 3)``.
    """
    return _paper_errors(phi, 3, stage2, aim)


def errors_four(phi) -> tuple[np.ndarray, np.ndarray]:
    """Four UAVs, two groups 90° apart, Eq. (29) (docs/model.md §3.1): ``e`` ``(B, 3)``, ``x`` ``(B, 4)``.

    Groups A = (1, 3) and B = (2, 4) merge, ``e_A = -wrap(φ_3 - φ_1)``, ``e_B = -wrap(φ_4 - φ_2)``,
    and their mid-bearings ``c_A, c_B`` open to 90°, ``e_g = π/2 - s wrap(c_B - c_A)`` with
    ``s = sign(wrap(c_B - c_A))``; ``x = (-e_A - s e_g/2, -e_B + s e_g/2, e_A - s e_g/2, e_B + s e_g/2)``.
    The three error rows are orthogonal, the zero is δ12 = δ14 = δ32 = π/2, δ13 = δ24 = 0.
    Why the groups are coupled through their mid-bearings and not UAVs 2 and 3 directly
    (which Theorem 6's k2 = k3 might suggest): docs/model.md §3.1.
    """
    return _paper_errors(phi, 4)


def slot_offsets(n_uavs: int, layout: str = "fan") -> np.ndarray:
    """Sorted slot offsets ``(n_uavs,)`` of the optimal placement about its centre (docs/model.md §2, ``optimal_bearings``)."""
    if n_uavs == 1:
        return np.zeros(1)
    return np.sort(optimal_bearings(n_uavs, layout, 0.0))


def errors_general(phi, layout: str = "fan") -> tuple[np.ndarray, np.ndarray]:
    """General N (docs/model.md §3.1): slot errors ``e_i = wrap(φ*_i - φ_i)``; ``x = e``; both ``(B, N)``.

    Slots ``φ*_i = φ_c + o_(rank i)``, ``o`` the sorted offsets of ``optimal_bearings(N, layout)``,
    ranks by angular order about the centre. The centre is the circular mean of the bearings
    refined to the arithmetic mean of the bearings unwrapped about it: then ``Σ e_i = 0``
    (the offsets sum to zero), ``e = o - (I - 11ᵀ/N) φ`` and ``Aᵀe = e``, so V̇ <= 0 holds
    exactly; the plain circular mean only approximates that.
    """
    phi = np.asarray(phi, dtype=np.float64)
    N = phi.shape[-1]
    c0 = np.angle(np.exp(1j * phi).sum(axis=-1))
    dev = wrap_angle(phi - c0[..., None])
    dev = dev - dev.mean(axis=-1, keepdims=True)
    rank = np.argsort(np.argsort(dev, axis=-1, kind="stable"), axis=-1)
    e = wrap_angle(slot_offsets(N, layout)[rank] - dev)
    return e, e


def heading_offsets(x, k, beta_max: float = BETA_MAX) -> np.ndarray:
    """``β_i = -clip(k_i x_i, -β_max, β_max)`` ``(B, N)`` (docs/model.md §3.1): the heading is ``θ_i + β_i``."""
    return _offset_uf(np.asarray(k) * x, beta_max)


def lyapunov_rate(x, k, speed, r, beta_max: float = BETA_MAX) -> np.ndarray:
    """Continuous-time ``V̇ = -Σ_i x_i v_i sin(clip(k_i x_i, ±β_max)) / r_i`` ``(B,)`` (docs/model.md §3.1)."""
    return -(x * speed * np.sin(np.clip(np.asarray(k) * x, -beta_max, beta_max)) / r).sum(axis=-1)


class GuideParams(NamedTuple):
    """What :class:`FeedbackGuidance` steers with, as its compiled decision takes it (one record
    in place of sixteen arguments; built per decision from the policy's attributes).

    ``ix``, ``iy``, ``ivx``, ``ivy``: indices of the target's position and velocity in the
    estimate; ``k`` ``(N,)``: the gains; ``paper``: the paper's laws (else the general law's ``x``
    is given); ``stage_threshold``: the 3-UAV law's stage-2 switch, ``π/2 - stage_tol`` [rad];
    ``beta_max`` [rad]; ``handover``, ``standoff`` [m] and ``kv_r0 = handover_k_v * standoff``
    [m/s]: the LGVF orbit; ``v_cruise``, ``v_min``, ``v_max`` [m/s]: the scenario's speeds;
    ``pace_gain`` [1/s], negative for no pacing; ``stage1_aim``: ``π/2 + stage_aim`` [rad].
    """

    ix: int
    iy: int
    ivx: int
    ivy: int
    k: np.ndarray
    paper: bool
    stage_threshold: float
    beta_max: float
    handover: bool
    standoff: float
    kv_r0: float
    v_cruise: float
    v_min: float
    v_max: float
    pace_gain: float
    stage1_aim: float


@njit(cache=True)
def _guide_kernel(states, est, time, stage_held, handed_held, x_general, params):
    # FeedbackGuidance.guidance for B envs in one call; an empty held latch starts afresh.
    # Returns heading, speed, the new stage and hand-over latches and whether any UAV is handed.
    # ``params``: a GuideParams as a plain tuple (numba types a named one in Python, ~us a call).
    p = GuideParams(*params)
    ix, iy, ivx, ivy, k, paper = p.ix, p.iy, p.ivx, p.ivy, p.k, p.paper
    stage_threshold, beta_max, handover, standoff, kv_r0 = (
        p.stage_threshold,
        p.beta_max,
        p.handover,
        p.standoff,
        p.kv_r0,
    )
    v_cruise, v_min, v_max, pace_gain, stage1_aim = p.v_cruise, p.v_min, p.v_max, p.pace_gain, p.stage1_aim
    B, N = states.shape[0], states.shape[1]
    heading, speed = np.empty((B, N)), np.empty((B, N))
    stage, handed = np.zeros(B, np.bool_), np.zeros((B, N), np.bool_)
    phi, rho, x, e, beta = np.empty(N), np.empty(N), np.empty(N), np.empty(max(N, 1)), np.empty(N)
    any_handed = False
    for b in range(B):
        tx, ty = est[b, ix], est[b, iy]
        for i in range(N):
            phi[i], rho[i] = _bearing_range(states[b, i, 0] - tx, states[b, i, 1] - ty)
        fresh = time[b] <= 0.0
        if paper:
            st = False
            if N == 3:
                now = _stage2_now_nb(phi[0], phi[2], stage_threshold)
                st = now if stage_held.shape[0] == 0 else _latch_nb(stage_held[b], now, fresh)
                stage[b] = st
            _paper_law(phi, st, e, x, stage1_aim)
        else:
            x[:] = x_general[b]
        for i in range(N):
            beta[i] = _offset_nb(k[i] * x[i], beta_max)
            speed[b, i] = v_cruise
        if paper and N == 3 and not st and pace_gain >= 0.0:
            beta[1], speed[b, 1] = _pace_middle(phi, rho, beta, p)
            if speed[b, 1] != v_cruise:
                any_handed = True  # not every speed is v_cruise
        for i in range(N):
            heading[b, i] = wrap_scalar(phi[i] + np.pi + beta[i])
            if handover:
                now = rho[i] < standoff
                h = now if handed_held.shape[0] == 0 else _latch_nb(handed_held[b, i], now, fresh)
                handed[b, i] = h
                if h:
                    any_handed = True
                    heading[b, i] = heading_scalar(
                        states[b, i, 0] - tx, states[b, i, 1] - ty, est[b, ivx], est[b, ivy], standoff, v_cruise, 1.0
                    )
                    speed[b, i] = clip_scalar(v_cruise + kv_r0 * x[i], v_min, v_max)
    return heading, speed, stage, handed, any_handed


class _Steers:
    """A :class:`FeedbackGuidance` attribute that :class:`GuideParams` is built from: setting it
    drops the cached record. Set-only (no ``__get__``), so a read finds the instance's own value
    at plain attribute speed; a decision pays nothing for the cache."""

    def __set_name__(self, owner, name):
        self.name = name

    def __set__(self, obj, value):
        obj.__dict__[self.name] = value
        obj.__dict__["_guide_params"] = None


_NO_STAGE, _NO_HANDED, _NO_X = np.zeros(0, np.bool_), np.zeros((0, 0), np.bool_), np.zeros((0, 0))


class FeedbackGuidance(Policy):
    """The paper's feedback guidance laws and the general-N law (docs/model.md §3.1, paper §4).

    Heading ``ψ_i = θ_i + β_i`` with ``β_i = -clip(k_i x_i, ±β_max)`` (see the module
    docstring), speed ``v_cruise``; inside the standoff radius a UAV hands over to the
    LGVF orbit of docs/model.md §3.2 (``baselines.lgvf.lgvf_heading``) and stays there for the episode.

    Args:
        k: gains, a number or one per UAV; ``None``: the paper's gains (2: (1.5, 1.5),
            3: (1.6, 1.58, 1.6), 4: 1.6 each) or 1.5 for the general law.
        law: ``"paper"`` (Eqs. 21, 26-27, 29; N = 2, 3, 4), ``"general"`` (slots, any N) or
            ``"auto"`` (paper where it exists, general otherwise).
        layout: slots of the general law, ``"fan"`` or ``"paired"`` (even N >= 4).
        handover: hand over to the LGVF orbit inside ``standoff``.
        standoff: the hand-over radius R0 [m] (20 km), also the LGVF orbit radius.
        handover_k_v: phase keeping on the orbit [1/s] **(chosen)** 0.005, LGVF's ``k_v``:
            ``v_i = clip(v_cruise + k_v R0 x_i, v_min, v_max)`` with the law's own ``x_i``.
            The orbit circulates counter-clockwise (φ grows) and ``x_i > 0`` asks for a larger
            φ_i, so the orbit keeps driving the approach geometry to its optimum instead of
            reshuffling it to LGVF's equal spacing; once every UAV is on the orbit
            ``Σ x_i = 0`` and ``V̇ = -k_v Σ x_i² <= 0`` (before the speed clip, which keeps
            the sign). 0 flies the orbit at ``v_cruise``.
        beta_max: heading-offset limit [rad], in (0, π); 0.8 π by default.
        stage_tol: the 3-UAV law enters stage 2 once ``δ13 >= π/2 - stage_tol`` [rad]
            **(chosen)** 5°: stage 1 approaches π/2 only asymptotically (ė ∝ e near the
            target angle), so a 1° switch comes late or never; 5° switches in finite time.
        stage_aim: stage 1 drives δ13 to ``π/2 + stage_aim`` [rad] (0 by default; aiming
            past π/2 is the other way to a finite-time switch, but with the paper's gains it
            makes UAVs 1 and 3 fly away from the target for longer).
        pace_gain: 3-UAV stage 1 only: UAV 2 (which the law flies straight in) is paced so
            that its range tracks the mean of UAVs 1 and 3: its desired closing speed is the
            outer UAVs' mean closing speed minus ``pace_gain`` times its lead [1/s]
            **(chosen)** 0.01 (100 m/s per 10 km). Below ``v_min`` it flies at ``v_min`` with
            a heading offset toward the bisector of 1 and 3 that gives that closing speed.
            Stage-1 V involves only UAVs 1 and 3, so pacing leaves V̇ unchanged.
            ``None``: no pacing (UAV 2 at ``v_cruise`` straight at the target).
    """

    name = "feedback"
    # what GuideParams reads: a new value rebuilds it at the next decision
    scenario, motion_model, k, law, beta_max = _Steers(), _Steers(), _Steers(), _Steers(), _Steers()
    handover, standoff, handover_k_v, stage_tol = _Steers(), _Steers(), _Steers(), _Steers()
    pace_gain, stage_aim = _Steers(), _Steers()

    def __init__(
        self,
        scenario,
        model,
        *,
        k=None,
        law: str = "auto",
        layout: str = "fan",
        handover: bool = True,
        standoff: float = 20_000.0,
        beta_max: float = BETA_MAX,
        handover_k_v: float = 0.005,
        stage_tol: float = np.deg2rad(5.0),
        pace_gain: float | None = 0.01,
        stage_aim: float = 0.0,
    ):
        super().__init__(scenario, model)
        N = self.n_uavs
        if law not in ("auto", "paper", "general"):
            raise ValueError(f"law must be 'auto', 'paper' or 'general', got {law!r}")
        if law == "paper" and N not in PAPER_GAINS:
            raise ValueError(f"the paper's laws exist for 2, 3 or 4 UAVs, not {N}; use law='general'")
        self.law = ("paper" if N in PAPER_GAINS else "general") if law == "auto" else law
        if layout not in ("fan", "paired"):
            raise ValueError(f"layout must be 'fan' or 'paired', got {layout!r}")
        if self.law == "general" and N > 1:
            optimal_bearings(N, layout)  # raises for a layout this N cannot take
        self.layout = layout
        if k is None:
            k = PAPER_GAINS[N] if self.law == "paper" else GENERAL_GAIN
        given = k
        try:
            k = (
                np.broadcast_to(np.asarray(k, dtype=np.float64), (N,))
                if np.ndim(k) == 0
                else np.asarray(k, dtype=np.float64)
            )
        except (TypeError, ValueError):
            k = np.full(1, np.nan)  # not numbers: refused below, naming what was given
        if k.shape != (N,) or not (np.isfinite(k).all() and (k > 0).all()):
            raise ValueError(f"k must be a positive gain or {N} positive gains, got {given!r}")
        self.k = k.copy()
        if not 0.0 < beta_max < np.pi:
            raise ValueError(f"beta_max must lie in (0, pi) rad, got {beta_max!r}")
        if not (np.isfinite(standoff) and standoff > 0):
            raise ValueError(f"standoff must be a positive distance [m], got {standoff!r}")
        if not (np.isfinite(handover_k_v) and handover_k_v >= 0):
            raise ValueError(f"handover_k_v must be a finite gain >= 0 [1/s], got {handover_k_v!r}")
        self.beta_max, self.standoff, self.handover = float(beta_max), float(standoff), bool(handover)
        self.handover_k_v = float(handover_k_v)
        if not 0.0 <= stage_tol < HALF_PI:
            raise ValueError(f"stage_tol must lie in [0, pi/2) rad, got {stage_tol!r}")
        self.stage_tol = float(stage_tol)
        if pace_gain is not None and not (np.isfinite(pace_gain) and pace_gain >= 0):
            raise ValueError(f"pace_gain must be a finite gain >= 0 [1/s] or None, got {pace_gain!r}")
        self.pace_gain = None if pace_gain is None else float(pace_gain)
        if not 0.0 <= stage_aim < HALF_PI:
            raise ValueError(f"stage_aim must lie in [0, pi/2) rad, got {stage_aim!r}")
        self.stage_aim = float(stage_aim)
        self._stage2 = None  # (B,) 3-UAV law: stage 2 reached
        self._handed = None  # (B, N) UAV handed over to the orbit

    def reset(self, seed: int | None = None) -> None:
        """New episode: clears the 3-UAV stage and the hand-over latches."""
        super().reset(seed)
        self._stage2 = self._handed = None

    @property
    def handed(self) -> np.ndarray | None:
        """``(B, N)`` bool, a copy: which UAVs of each env have handed over to the LGVF orbit
        this episode (latched until time 0 or :meth:`reset`); ``None`` before the first
        decision after :meth:`reset` and without ``handover``."""
        return None if self._handed is None else self._handed.copy()

    @property
    def stage2_latch(self) -> np.ndarray | None:
        """``(B,)`` bool, a copy: whether the 3-UAV paper law has latched stage 2 in each env this
        episode (as of the last decision); ``None`` before the first decision after :meth:`reset`
        and for other laws.
        :meth:`stage2` gives the stage a new picture would be steered in."""
        return None if self._stage2 is None else self._stage2.copy()

    # -- the law -------------------------------------------------------------------
    def errors(self, phi, stage2=None) -> tuple[np.ndarray, np.ndarray]:
        """``(e, x)`` of the active law at bearings ``phi`` ``(B, N)``; ``V = |e|²/2``.

        ``stage2`` ``(B,)`` selects the 3-UAV stage (default: stage 2 where
        ``δ13 >= π/2 - stage_tol``, without the latch).
        """
        N = phi.shape[-1]
        if self.law == "general":
            return errors_general(phi, self.layout)
        if N == 2:
            return errors_two(phi)
        if N == 3:
            if stage2 is None:
                stage2 = _stage2_now_uf(phi[..., 0], phi[..., 2], HALF_PI - self.stage_tol)
            return errors_three(phi, stage2, HALF_PI + self.stage_aim)
        return errors_four(phi)

    def _latched(self, latch, now, fresh):
        # a latch lives for one episode: time 0 (or a new batch size) starts it afresh
        if latch is None or latch.shape != now.shape:
            return now.copy()
        fresh = fresh.reshape(fresh.shape + (1,) * (now.ndim - fresh.ndim))
        return _latch_uf(latch, now, fresh)

    def stage2(self, team: TeamPicture, phi=None) -> np.ndarray:
        """``(B,)`` whether the 3-UAV law is in stage 2 for this picture (does not update the latch)."""
        if phi is None:
            phi, _ = bearings_and_ranges(team.uav_states, self.estimate_xy(team))
        now = _stage2_now_uf(phi[..., 0], phi[..., 2], HALF_PI - self.stage_tol)
        return self._latched(self._stage2, now, np.asarray(team.time) <= 0)

    def lyapunov(self, team: TeamPicture) -> np.ndarray:
        """``V = |e|²/2`` ``(B,)`` of the active law and stage (docs/model.md §3.1)."""
        phi, _ = bearings_and_ranges(team.uav_states, self.estimate_xy(team))
        st = self.stage2(team, phi) if (self.law == "paper" and self.n_uavs == 3) else None
        e, _ = self.errors(phi, st)
        return 0.5 * (e**2).sum(axis=-1)

    def guidance(self, team: TeamPicture) -> tuple[np.ndarray, np.ndarray]:
        """Heading ``(B, N)`` [rad] and speed ``(B, N)`` [m/s] commands; updates the latches."""
        heading, speed, _ = self._guide(team)
        return heading, speed

    def _guide(self, team: TeamPicture):
        # guidance() and whether any UAV flies the orbit (else every speed is v_cruise)
        s, est = np.asarray(team.uav_states), np.asarray(team.estimate)
        if s.ndim != 3 or s.shape[1] != self.n_uavs or s.shape[2] < 3 or est.ndim != 2 or len(est) != len(s):
            raise ValueError(
                f"team picture for {self.n_uavs} UAVs wants uav_states (B, {self.n_uavs}, 4) and "
                f"estimate (B, n), got {s.shape} and {est.shape}"
            )
        B = s.shape[0]
        t = np.asarray(team.time)
        if t.shape != (B,):
            t = np.broadcast_to(t.reshape(-1) if t.size == B else t, (B,))
        # the general law sorts its slots in numpy; the kernel then steers with its x
        x_general = _NO_X
        if self.law == "general":
            x_general = self.errors(bearings_and_ranges(s, self.estimate_xy(team))[0])[1]
        paper3 = self.law == "paper" and self.n_uavs == 3
        st = self._stage2 if paper3 and self._stage2 is not None and self._stage2.shape == (B,) else _NO_STAGE
        held = self._handed
        if not (self.handover and held is not None and held.shape == (B, self.n_uavs)):
            held = _NO_HANDED
        heading, speed, stage, handed, any_handed = _guide_kernel(s, est, t, st, held, x_general, self._params())
        if paper3:
            self._stage2 = stage
        if self.handover:
            self._handed = handed
        return heading, speed, any_handed

    def _params(self) -> tuple:
        # the GuideParams of the attributes as they are now, as the kernel takes it (cached: an
        # attribute it reads drops the cache when set, see _Steers)
        p = self._guide_params
        if p is None:
            p = self._guide_params = self._build_params()
        return p

    def _build_params(self) -> tuple:
        sc = self.scenario
        (i, j), (vi, vj) = self.motion_model.pos_idx, self.motion_model.vel_idx
        return tuple(
            GuideParams(
                ix=i,
                iy=j,
                ivx=vi,
                ivy=vj,
                k=self.k,
                paper=self.law == "paper",
                stage_threshold=HALF_PI - self.stage_tol,
                beta_max=self.beta_max,
                handover=self.handover,
                standoff=self.standoff,
                kv_r0=self.handover_k_v * self.standoff,
                v_cruise=float(sc.v_cruise),
                v_min=float(sc.v_min),
                v_max=float(sc.v_max),
                pace_gain=-1.0 if self.pace_gain is None else self.pace_gain,
                stage1_aim=HALF_PI + self.stage_aim,
            )
        )

    def decide(self, team: TeamPicture, obs) -> np.ndarray:
        """``(B, N, 2)`` actions from :meth:`guidance` through the turn-rate limit (docs/model.md §1.1)."""
        heading, speed, any_handed = self._guide(team)
        # with no UAV on the orbit (or paced) every speed is v_cruise: command()'s default is the same fraction
        return self.command(team, heading, speed if any_handed else None)


__all__ = [
    "FeedbackGuidance",
    "bearings_and_ranges",
    "errors_two",
    "errors_three",
    "errors_four",
    "errors_general",
    "heading_offsets",
    "lyapunov_rate",
    "slot_offsets",
    "PAPER_GAINS",
]
