"""Lyapunov guidance vector field (LGVF) standoff tracking with phase keeping (docs/model.md §3.2).

Paper §5.2, after Frew, Lawrence and Morris (2008). With the relative position
``(x, y) = p_i - p̂_t``, ``ρ = |(x, y)|``, standoff radius ``R0`` and desired speed ``v_d``:

    v_field = -v_d / (ρ (ρ² + R0²)) * [ x (ρ² - R0²) + y (2 ρ R0),
                                        y (ρ² - R0²) - x (2 ρ R0) ]

``|v_field| = v_d`` everywhere; far out it points at the target, on the circle ``ρ = R0``
it circulates counter-clockwise, and ``ρ = R0`` is its globally attracting limit cycle.
The moving-target form adds the estimated target velocity; the heading command is the
direction of the sum. Phase keeping works through speed:
``v_i = clip(v_d + k_v R0 e_i, v_min, v_max)``, with ``e_i`` the phase error of UAV i, but
only inside a gate ``ρ_i <= gate R0`` (default 1.5 R0); farther out a UAV flies at ``v_d``.
Phase keeping belongs to the orbit (the cited standoff-tracking laws keep phase *on* the
circle): applied from 100 km out it would spread the bearings during the approach, i.e. the
baseline would triangulate, which the paper's LGVF runs do not show (docs/model.md §3.2).
``gate=None`` gives the always-on form.

:func:`field_scalar` is the one implementation of the field (compiled, one relative position):
:func:`lgvf_field` and :func:`lgvf_heading` loop it over arrays, and ``baselines.feedback``
calls it through :func:`heading_scalar` for its hand-over orbit.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from uavtrack_env.team import TeamPicture

from .policy import Policy

_TWO_PI = 2.0 * np.pi


@njit(cache=True)
def field_scalar(x, y, r0, v_d, direction):
    """The field ``(vx, vy)`` at one relative position (compiled; the formula of :func:`lgvf_field`)."""
    rho = math.hypot(x, y)
    if rho > 0.0:
        ux, uy = x / rho, y / rho
    else:
        ux, uy = 1.0, 0.0
    c = -v_d / (rho * rho + r0 * r0)
    rad = rho * rho - r0 * r0
    tan = 2.0 * rho * r0 * direction
    return c * (ux * rad + uy * tan), c * (uy * rad - ux * tan)


@njit(cache=True)
def heading_scalar(x, y, vtx, vty, r0, v_d, direction):
    """Moving-target LGVF heading at one relative position (compiled; see :func:`lgvf_heading`)."""
    vx, vy = field_scalar(x, y, r0, v_d, direction)
    return math.atan2(vy + vty, vx + vtx)


@njit(cache=True)
def _field_rows(rel, r0, v_d, direction):
    out = np.empty(rel.shape)
    for m in range(rel.shape[0]):
        out[m, 0], out[m, 1] = field_scalar(rel[m, 0], rel[m, 1], r0, v_d, direction)
    return out


@njit(cache=True)
def _heading_rows(rel, vel, r0, v_d, direction):
    out = np.empty(rel.shape[0])
    for m in range(rel.shape[0]):
        out[m] = heading_scalar(rel[m, 0], rel[m, 1], vel[m, 0], vel[m, 1], r0, v_d, direction)
    return out


def lgvf_field(rel_xy, standoff: float = 20_000.0, v_d: float = 110.0, direction: int = 1) -> np.ndarray:
    """LGVF velocity ``(..., 2)`` at relative positions ``rel_xy = p_i - p̂_t`` ``(..., 2)`` (docs/model.md §3.2).

        v = -v_d / (ρ (ρ² + R0²)) [x (ρ² - R0²) + d y 2ρR0,  y (ρ² - R0²) - d x 2ρR0]

    ``d = +1`` circulates counter-clockwise on the circle, ``d = -1`` clockwise. Written with
    the unit vector ``u = (x, y)/ρ`` so that it stays finite at ρ = 0 (there ``u`` is taken
    as +x and the field points straight out at speed v_d).
    """
    rel = np.asarray(rel_xy, dtype=np.float64)
    if rel.ndim == 0 or rel.shape[-1] != 2:
        raise ValueError(f"rel_xy must have shape (..., 2), got {rel.shape}")
    return _field_rows(rel.reshape(-1, 2), float(standoff), float(v_d), float(direction)).reshape(rel.shape)


@njit(cache=True)
def _phase_error_row(phi, separation, direction, err):
    # one team's phase errors (see phase_errors); a stable sort keeps tied UAVs in index order
    N = phi.shape[0]
    if N < 2:
        err[:] = 0.0
        return
    p = np.mod(direction * phi, _TWO_PI)
    order = np.argsort(p, kind="mergesort")
    excess = np.empty(N)
    for k in range(N):
        nxt = p[order[(k + 1) % N]] + (_TWO_PI if k == N - 1 else 0.0)
        gap = nxt - p[order[k]]
        if N == 2:
            small_first = (p[order[1]] - p[order[0]]) <= np.pi
            want = separation if (k == 0) == small_first else _TWO_PI - separation
        else:
            want = _TWO_PI / N
        excess[k] = gap - want
    for k in range(N):
        err[order[k]] = 0.5 * (excess[k] - excess[k - 1])  # k - 1 = -1 wraps to the last, as np.roll


@njit(cache=True)
def _phase_error_rows(phi, separation, direction, err):
    for m in range(phi.shape[0]):
        _phase_error_row(phi[m], separation, direction, err[m])


def phase_errors(phi, separation: float = np.pi / 2, direction: int = 1) -> np.ndarray:
    """Phase error ``e_i`` [rad] of each UAV on the orbit, ``(..., N)`` from phases ``(..., N)`` (docs/model.md §3.2).

    Phases are the bearings ``φ_i`` of the UAVs seen from the target. Sorted along the
    direction of circulation, UAV i has a gap ``g_i`` to the UAV ahead and a desired gap
    ``g*_i``; its error is ``e_i = ((g_i - g*_i) - (g_{i-1} - g*_{i-1})) / 2`` (positive:
    too far behind the UAV ahead, so speed up). N >= 3 wants equal gaps ``2π/N``; N = 2
    wants one gap of ``separation`` (π/2 by default) and the other ``2π - separation``, the
    smaller gap taking ``separation``. The errors sum to zero, so the mean speed stays v_d,
    and ``ġ_i = (v_{i+1} - v_i) / R0`` makes the gaps a consensus that converges.
    """
    p = np.ascontiguousarray(np.asarray(phi, dtype=np.float64))
    if p.ndim == 0:
        raise ValueError(f"phases must have shape (..., N), got shape {p.shape}")
    out = np.empty_like(p)
    _phase_error_rows(p.reshape(-1, p.shape[-1]), float(separation), float(direction), out.reshape(-1, p.shape[-1]))
    return out


def lgvf_heading(rel_xy, target_vel, standoff: float, v_d: float, direction: int = 1) -> np.ndarray:
    """Heading command ``(...)`` of the moving-target LGVF: ``atan2`` of ``v_field + v̂_t`` (docs/model.md §3.2).

    ``rel_xy`` ``(B, N, 2)``, ``target_vel`` ``(B, 2)`` (the estimated target velocity).
    """
    rel = np.asarray(rel_xy, dtype=np.float64)
    if rel.ndim == 0 or rel.shape[-1] != 2:
        raise ValueError(f"rel_xy must have shape (..., 2), got {rel.shape}")
    vel = np.asarray(target_vel, dtype=np.float64)[..., None, :]
    if vel.shape != rel.shape:
        shape = np.broadcast_shapes(rel.shape, vel.shape)
        rel, vel = np.broadcast_to(rel, shape), np.broadcast_to(vel, shape)
    return _heading_rows(rel.reshape(-1, 2), vel.reshape(-1, 2), float(standoff), float(v_d), float(direction)).reshape(
        rel.shape[:-1]
    )


class HandOver:
    """The hand-over to the LGVF orbit (docs/model.md §3.1): a UAV that has come inside ``standoff``
    of the estimate flies the orbit (moving-target field at cruise speed, no phase keeping) for
    the rest of its episode. The latch a planner or heuristic keeps beside its own law
    (``baselines.rho``, ``baselines.simple.OffsetPursuit``; feedback guidance has its own, with
    phase keeping, inside its compiled kernel)."""

    def __init__(self, standoff: float = 20_000.0):
        if not (np.isfinite(standoff) and standoff > 0):
            raise ValueError(f"standoff must be a positive distance [m], got {standoff!r}")
        self.standoff = float(standoff)
        self.handed: np.ndarray | None = None  # (B, N), latched for the episode

    def reset(self) -> None:
        """Forget the latch (a new episode)."""
        self.handed = None

    def update(self, policy: Policy, team: TeamPicture) -> np.ndarray:
        """``(B, N)`` bool: the UAVs on the orbit after this picture (an env at time 0 starts afresh)."""
        rel = team.uav_states[..., :2] - policy.estimate_xy(team)[:, None, :]
        now = np.hypot(rel[..., 0], rel[..., 1]) < self.standoff
        if self.handed is None or self.handed.shape != now.shape:
            self.handed = now
        else:
            fresh = np.asarray(team.time).reshape(-1) <= 0.0
            self.handed = np.where(fresh[:, None], now, self.handed | now)
        return self.handed

    def apply(self, policy: Policy, team: TeamPicture, actions: np.ndarray) -> np.ndarray:
        """``actions`` ``(B, N, 2)`` with the rows of the UAVs handed over at the last :meth:`update`
        replaced by the orbit's (in place)."""
        handed = self.handed
        if handed is not None and handed.any():
            rel = team.uav_states[..., :2] - policy.estimate_xy(team)[:, None, :]
            heading = lgvf_heading(rel, policy.estimate_vel(team), self.standoff, policy.scenario.v_cruise)
            actions[handed] = policy.command(team, heading)[handed]
        return actions


class LGVF(Policy):
    """LGVF standoff tracking with speed-based phase keeping (docs/model.md §3.2, paper §5.2).

    Heading: the direction of ``lgvf_field(p_i - p̂_t) + v̂_t``; speed inside the gate
    ``ρ_i <= gate R0``: ``clip(v_d + k_v R0 e_i, v_min, v_max)`` with ``e_i`` from
    :func:`phase_errors` (N = 2 keeps π/2 apart, N >= 3 keeps 2π/N); outside it ``v_d``.

    Args:
        standoff: orbit radius R0 [m] (20 km).
        v_d: desired speed [m/s]; ``None`` takes the scenario's ``v_cruise`` (110 m/s).
        k_v: phase-keeping gain [1/s] **(chosen)** 0.005: ``k_v R0`` = 100 m/s per rad of
            error, so the speed saturates beyond 11° (fast side) / 23° (slow side) of error
            and the gaps settle within ~1000 s on a 20 km orbit.
        direction: +1 counter-clockwise orbit, -1 clockwise.
        separation: the N = 2 phase separation [rad] (π/2).
        gate: phase keeping acts on UAV i only while ``ρ_i <= gate * standoff`` **(chosen)**
            1.5; outside it the UAV flies at ``v_d``. ``None`` (or ``inf``): always on.
    """

    name = "lgvf"

    def __init__(
        self,
        scenario,
        model,
        *,
        standoff: float = 20_000.0,
        v_d: float | None = None,
        k_v: float = 0.005,
        direction: int = 1,
        separation: float = np.pi / 2,
        gate: float | None = 1.5,
    ):
        super().__init__(scenario, model)
        if not (np.isfinite(standoff) and standoff > 0):
            raise ValueError(f"standoff must be a positive distance [m], got {standoff!r}")
        self.v_d = float(scenario.v_cruise if v_d is None else v_d)
        if not (np.isfinite(self.v_d) and self.v_d > 0):
            raise ValueError(f"v_d must be a positive speed [m/s], got {v_d!r}")
        if not (np.isfinite(k_v) and k_v >= 0):
            raise ValueError(f"k_v must be a finite gain >= 0 [1/s], got {k_v!r}")
        if direction not in (1, -1):
            raise ValueError(f"direction must be +1 (counter-clockwise) or -1 (clockwise), got {direction!r}")
        if not 0.0 < separation < np.pi:
            raise ValueError(f"separation must lie in (0, pi) rad, got {separation!r}")
        if gate is not None and not (gate > 0 and not np.isnan(gate)):
            raise ValueError(f"gate must be a positive multiple of the standoff radius or None, got {gate!r}")
        self.gate = np.inf if gate is None else float(gate)
        self.standoff, self.k_v = float(standoff), float(k_v)
        self.direction, self.separation = int(direction), float(separation)

    def guidance(self, team: TeamPicture) -> tuple[np.ndarray, np.ndarray]:
        """Heading ``(B, N)`` [rad] and speed ``(B, N)`` [m/s] commands from the team picture."""
        sc = self.scenario
        rel = team.uav_states[..., :2] - self.estimate_xy(team)[:, None, :]
        heading = lgvf_heading(rel, self.estimate_vel(team), self.standoff, self.v_d, self.direction)
        # the bearing seen from the target (models.fim.bearings_from_target) of the offsets already
        # formed: the checked function would re-form them, +2 us a decision (~60 % of LGVF's)
        phi = np.arctan2(rel[..., 1], rel[..., 0])
        err = phase_errors(phi, self.separation, self.direction)
        speed = np.clip(self.v_d + self.k_v * self.standoff * err, sc.v_min, sc.v_max)
        if np.isfinite(self.gate):
            outside = np.hypot(rel[..., 0], rel[..., 1]) > self.gate * self.standoff
            speed = np.where(outside, np.clip(self.v_d, sc.v_min, sc.v_max), speed)
        return heading, speed

    def decide(self, team: TeamPicture, obs) -> np.ndarray:
        """``(B, N, 2)`` actions: the LGVF heading and the phase-keeping speed."""
        return self.command(team, *self.guidance(team))


__all__ = ["HandOver", "LGVF", "lgvf_field", "lgvf_heading", "phase_errors", "field_scalar", "heading_scalar"]
