"""Receding horizon optimisation, RHO (docs/model.md §3.3, paper §5.1 Eq. (33)).

Every re-plan solves, for all envs of the batch at once,

    max_u  f(u) = sum_{j=1..Np} -log det E^T P_j E          (position marginal of P_j = Y_j^-1)
    P_{j+1} = (  (F_m P_j F_m^T + Q_m)^-1 + E J_N(p_{j+1}, F_m^{j+1} x0) E^T  )^-1,   P_0 = team covariance
    u in [-1, 1]^{N x Np}:  turn-rate fractions, each held for m steps of Ts, speed = v_cruise

with ``E`` the ``n x 2`` selector of the position states and ``J_N`` the position FIM of docs/model.md §2,
summed from the scenario's sensor entry, or from each UAV's own entry in a mixed team
(``sensors.SENSOR_TABLE``: its ``plan_information`` and the derivative ``plan_information_vjp``;
RHO refuses a sensor without them).
The UAV path is integrated at Ts resolution with the simulator's own explicit-Euler step
(docs/model.md §1.1), so the planned points are the points the simulator will fly.

Solver: bounded quasi-Newton (scipy L-BFGS-B) on the exact analytic gradient, one stacked
problem over all envs that re-plan (the objective is a sum over envs). Each env starts from
the better of its warm starts (the previous plan shifted to the present, the feedback
guidance's controls rolled out over the horizon, ...) and keeps the start wherever the
solver did not improve on it, so a plan is never worse than its warm start. The objective and
its gradient are one compiled call over all envs of the solve (:mod:`baselines.rho_objective`).

Beyond the paper: the information alone is myopic. At 100 km the range scans carry some
400 times the information of the bearing scans (docs/model.md §2, R ~ 17), so once the bearings are
spread, flying *away* for 90 s costs about 0.01 nats, while turning back costs more (the turn
moves the bearings): from a formed geometry and a plan that flies away, the solver keeps
flying away, which is the divergence of the paper's Fig. 12. Nor does a 90 s horizon see what
closing in buys over the next 1000 s (the bearing information grows as 1/r^2), so a planner free
to fly across the line of sight triangulates first and arrives late or never. The objective
therefore carries a **closing cone**: ``closing_weight * sum_{i,j} max(0, closing_cos - cos beta_ij)^2``
(``beta_ij``: heading of UAV i relative to its line of sight to the predicted target at planning
point j, so ``cos beta`` is the closing range rate over the speed). Inside the cone,
``|beta| <= acos(closing_cos)``, only the information decides; outside it the penalty grows
quadratically. ``closing_cos`` = 0.5 (60 degrees) **(chosen)** from the arrival rule
(docs/model.md §4.4): a team inside the cone closes at half its speed or faster, which is what the
corridor asks after its grace, so RHO keeps the rule by construction rather than by tuning;
and a 60-degree offset still spreads the bearings about as fast as flying across the line of sight
(the closing raises the bearing rate v sin beta / r: two UAVs reach 90 degrees from 113 km in ~750 s
at 60 degrees, ~810 s at 90). ``closing_cos = 0`` is the earlier range-opening penalty
(tangential flight free), ``closing_weight = 0`` the bare objective.

**Hand-over.** Like feedback guidance (docs/model.md §3.1), a UAV inside ``standoff`` (R0 = 20 km) of
the estimate hands over to the LGVF orbit (docs/model.md §3.2) and flies it for the rest of the
episode; an env whose UAVs have all handed over stops planning. The planner is for the approach,
the stage the paper poses it for; without the hand-over (``handover=False``) it plans on inside
R0, where nothing in its objective keeps it off the target.

With ``handover=False`` the planner keeps planning inside the standoff, where the paper is
silent. The bearing information grows as 1/r^2, so in the planner the range is clamped at ``min_range``:
the objective and its gradient stay finite even when a UAV passes over the estimate.
"""

from __future__ import annotations

import copy
import time
from dataclasses import replace
from typing import NamedTuple

import numpy as np
import scipy
from scipy.optimize import Bounds, minimize

from uavtrack_env.models.fim import bearing_separations
from uavtrack_env.models.kinematics import fraction_from_speed, wrap_angle
from uavtrack_env.team import TeamPicture

from .lgvf import HandOver
from .policy import Policy
from .rho_objective import fly_segment, objective_batch, path_batch, plan_sensor

#: Bounds of one plan: planning steps, and simulator steps (Np * m) it spans
MAX_HORIZON_STEPS = 200
MAX_PLAN_STEPS = 20_000
#: Warm starts understood by name (a callable ``f(policy, team) -> (B, N, Np)`` works too).
WARM_STARTS = ("shift", "feedback", "pursuit", "straight")


class RecedingHorizon(Policy):
    """RHO of docs/model.md §3.3: maximise the predicted position information over ``Np`` steps of ``m Ts``.

    Args:
        scenario, model: as for every :class:`Policy` (the filter's MotionModel gives F, Q). The
            scenario's sensor entry, or each UAV's in a mixed team, gives the information of a
            planned scan and its derivative (``plan_information``, ``plan_information_vjp``); one
            without them is refused with a ``ValueError`` naming it.
        horizon_steps: ``Np``, planning steps (paper: 9).
        step_multiple: ``m``, simulator steps per planning step (docs/model.md §3.3, chosen: 10).
        replan_every: simulator steps between re-plans; in between the plan is flown
            (step ``e`` after a plan applies ``u[:, e // m]``). 1 = re-plan every decision.
        tol: solver tolerance in nats of the summed log det per env (mean over the envs of a
            stacked solve): L-BFGS-B stops when an iteration improves the objective by less
            than ``tol`` (``ftol``) or the projected gradient falls below ``tol`` (``gtol``).
        maxiter: iteration cap of one solve.
        min_range: range clamp [m] of the planner's sensor information (default: the
            scenario's ``min_fuse_range``, at least 1 m): the filter fuses nothing closer.
        closing_weight: weight of the closing cone (module notes) **(chosen)** 1.0 per unit
            ``(closing_cos - cos beta)^2`` and planning point; 0 = docs/model.md §3.3's objective alone.
        closing_cos: the cone's edge, ``cos`` of the largest heading offset from the line of sight
            that costs nothing **(chosen)** 0.5 (60 degrees, the arrival rule's closing fraction);
            0 = only an opening range costs (the planner before the arrival rule).
        handover: hand each UAV over to the LGVF orbit inside ``standoff`` of the estimate (module notes).
        standoff: the hand-over radius R0 [m], also the orbit's radius (default 20 km, feedback's).
        warm_starts: candidates tried per env, the best kept: ``"shift"`` (previous plan
            shifted to now), ``"feedback"`` (FeedbackGuidance rolled out over the horizon;
            ``"pursuit"`` stands in when it is not importable), ``"pursuit"``, ``"straight"``
            (u = 0), or callables ``f(policy, team) -> (B, N, Np)``.
        feedback_params: keyword arguments for the FeedbackGuidance used as warm start.
    """

    name = "rho"

    def __init__(
        self,
        scenario,
        model,
        *,
        horizon_steps: int = 9,
        step_multiple: int = 10,
        replan_every: int = 1,
        tol: float = 1e-4,
        maxiter: int = 60,
        min_range: float | None = None,
        closing_weight: float = 1.0,
        closing_cos: float = 0.5,
        handover: bool = True,
        standoff: float = 20_000.0,
        warm_starts=("shift", "feedback"),
        feedback_params: dict | None = None,
    ):
        super().__init__(scenario, model)
        # the scenario's sensor entry (or each UAV's) gives the information of a planned scan and
        # its derivative; an entry without them is refused here, before any planning
        #: the sensors the objective plans with (a ``rho_objective.PlanSensor``: the team's entry, or
        #: one per UAV), and what keeps their compiled functions alive (replace both together)
        self.sensor, self.sensor_keep = plan_sensor(scenario)
        if len(self.sensor.funcs) not in (1, self.n_uavs):
            raise ValueError(f"sensor={scenario.sensor!r}: give one entry for the team or one per UAV ({self.n_uavs})")
        for name, v in (
            ("horizon_steps", horizon_steps),
            ("step_multiple", step_multiple),
            ("replan_every", replan_every),
            ("maxiter", maxiter),
        ):
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if horizon_steps > MAX_HORIZON_STEPS or horizon_steps * step_multiple > MAX_PLAN_STEPS:
            raise ValueError(
                f"horizon_steps={horizon_steps} x step_multiple={step_multiple}: at most {MAX_HORIZON_STEPS} "
                f"planning steps and {MAX_PLAN_STEPS} simulator steps a plan (the solve holds arrays of that "
                "length per env and UAV, and the look-ahead already spans the approach)"
            )
        if not tol > 0:
            raise ValueError(f"tol must be > 0, got {tol!r}")
        for w in warm_starts:
            if not callable(w) and w not in WARM_STARTS:
                raise ValueError(f"unknown warm start {w!r}; use {WARM_STARTS} or a callable")
        sc = scenario
        self.Np, self.m = int(horizon_steps), int(step_multiple)
        self.replan_every, self.tol, self.maxiter = int(replan_every), float(tol), int(maxiter)
        if not closing_weight >= 0:
            raise ValueError(f"closing_weight must be >= 0, got {closing_weight!r}")
        self.closing_weight = float(closing_weight)
        if not -1.0 <= closing_cos <= 1.0:
            raise ValueError(f"closing_cos must lie in [-1, 1], got {closing_cos!r}")
        self.closing_cos = float(closing_cos)
        if not isinstance(handover, (bool, np.bool_)):
            raise ValueError(f"handover must be true or false, got {handover!r}")
        #: the hand-over latch to the LGVF orbit (None without ``handover``)
        self._orbit = HandOver(standoff) if handover else None
        self.warm_starts = tuple(warm_starts)
        self.min_range = float(min_range if min_range is not None else max(sc.min_fuse_range, 1.0))
        if not self.min_range > 0:
            raise ValueError(f"min_range must be > 0, got {min_range!r}")
        self.model_m = model.power(self.m)
        self._F, self._Q = self.model_m.F, self.model_m.Q
        # F_m^j x0 for j = 1..Np gives the predicted target of every planning point
        self._Fpow = np.stack([np.linalg.matrix_power(self._F, j) for j in range(1, self.Np + 1)])
        self._pi = list(model.pos_idx)
        self._a, self._c = self.sensor.a, self.sensor.inv_st2
        self._s0 = self.min_range**2
        self._aw = sc.dt * sc.omega_max  # heading change of one step at full turn
        self._dv = sc.dt * sc.v_cruise  # distance of one step
        self._speed_frac = float(fraction_from_speed(sc.v_cruise, sc.v_min, sc.v_max))
        self.feedback_params = dict(feedback_params or {})
        self._fb = None
        self._fb_failed = False
        self.plan_latency_s: list[float] = []
        self.last_solve: dict = {}
        self._clear()

    # -- episode -------------------------------------------------------------------
    def _clear(self):
        self._plan = None  # (B, N, Np) current plans
        self._plan_step = None  # (B,) simulator step at which each plan starts
        if getattr(self, "_orbit", None) is not None:
            self._orbit.reset()

    def reset(self, seed: int | None = None) -> None:
        """Start a new episode: forget the plans (docs/model.md §3.3)."""
        super().reset(seed)
        self._clear()
        if self._fb is not None:
            self._fb.reset(seed)

    @property
    def current_plan(self) -> np.ndarray | None:
        """``(B, N, Np)``, a copy: the turn-rate fractions each env is flying (segment ``j`` held
        for ``m`` steps from :attr:`plan_step`); ``None`` before the first decision after :meth:`reset`."""
        return None if self._plan is None else self._plan.copy()

    @property
    def plan_step(self) -> np.ndarray | None:
        """``(B,)`` int, a copy: the simulator step at which each env's :attr:`current_plan` was
        made; ``None`` before the first decision after :meth:`reset`."""
        return None if self._plan_step is None else self._plan_step.copy()

    @property
    def handed(self) -> np.ndarray | None:
        """``(B, N)`` bool, a copy: which UAVs have handed over to the LGVF orbit this episode;
        ``None`` before the first decision after :meth:`reset` or without ``handover``."""
        handed = None if self._orbit is None else self._orbit.handed
        return None if handed is None else handed.copy()

    @property
    def feedback_guidance(self):
        """The FeedbackGuidance behind the ``"feedback"`` warm start (its scenario's dt is ``m Ts``),
        which sees every real team picture; ``None`` until the first decision that uses it, or
        when ``baselines.feedback`` is not importable. For inspection (e.g. its ``stage2``): its
        decisions would move the latches this policy relies on."""
        return self._fb

    def median_plan_latency_us(self) -> float:
        """Median wall time of one re-plan per env [µs] (equals the decision latency at replan_every = 1)."""
        return float(np.median(self.plan_latency_s) * 1e6) if self.plan_latency_s else float("nan")

    # -- decisions -------------------------------------------------------------------
    def decide(self, team: TeamPicture, obs=None) -> np.ndarray:
        """Fly the plan; re-plan the envs whose plan is ``replan_every`` steps old (or missing)."""
        B, N = team.uav_states.shape[:2]
        if "feedback" in self.warm_starts and self._feedback() is not None:
            # the guidance latches (3-UAV stage, hand-over) follow the real team, not the rollouts
            self._fb.decide(team, None)
        step = np.rint(np.asarray(team.time, dtype=float) / self.scenario.dt).astype(np.int64)
        if self._plan is None or self._plan.shape[0] != B:
            self._plan = np.zeros((B, N, self.Np))
            self._plan_step = np.full(B, np.iinfo(np.int64).min // 2)
            fresh = np.ones(B, dtype=bool)
        else:
            fresh = np.zeros(B, dtype=bool)
        age = step - self._plan_step
        # a reset env's clock runs backwards; its old plan means nothing
        fresh |= age < 0
        todo = fresh | (age >= self.replan_every)
        handed = self._orbit.update(self, team) if self._orbit is not None else None
        if handed is not None:
            todo &= ~handed.all(axis=1)  # nothing left to plan
        if todo.any():
            t0 = time.perf_counter()
            idx = np.flatnonzero(todo)
            sub = team.take(idx)
            prev = None
            valid = ~fresh[idx] & (age[idx] < self.Np * self.m)
            if valid.any():
                prev = (self._plan[idx], age[idx], valid)
            self._plan[idx] = self.plan(sub, prev)
            self._plan_step[idx] = step[idx]
            self.plan_latency_s.append((time.perf_counter() - t0) / len(idx))
        seg = np.clip((step - self._plan_step) // self.m, 0, self.Np - 1)
        turn = self._plan[np.arange(B), :, seg]
        act = np.stack([turn, np.full_like(turn, self._speed_frac)], axis=-1)
        if handed is not None and handed.any():
            act = self._orbit.apply(self, team, act)
        return act

    # -- planning -------------------------------------------------------------------
    def plan(self, team: TeamPicture, prev=None) -> np.ndarray:
        """Solve Eq. (33) of docs/model.md §3.3 for every env of ``team``; returns ``u`` ``(B, N, Np)``.

        ``prev``: ``(u_prev (B, N, Np), age (B,) steps since it was made, valid (B,) bool)``
        for the shifted warm start. Records the solve in :attr:`last_solve`.
        """
        ctx = self.context(team)
        B, N = ctx["pos0"].shape[:2]
        cands, names = [], []
        for w in self.warm_starts:
            if w == "shift":
                if prev is None:
                    continue
                u_prev, age, valid = prev
                u = self.shift(u_prev, age)
                # envs without a previous plan get a candidate that can never win
                cands.append((u, valid))
            else:
                u = self._named_guess(w, team, ctx) if not callable(w) else np.asarray(w(self, team), float)
                if u is None:
                    continue
                cands.append((np.clip(u.reshape(B, N, self.Np), -1.0, 1.0), np.ones(B, dtype=bool)))
            names.append(w if isinstance(w, str) else getattr(w, "__name__", "callable"))
        covered = np.any([ok for _, ok in cands], axis=0) if cands else np.zeros(B, dtype=bool)
        if not covered.all():
            # an env with no usable warm start flies straight (u = 0) as its start
            cands.append((np.zeros((B, N, self.Np)), ~covered))
            names.append("straight")
        vals = np.stack([np.where(ok, self.objective(u, ctx)[0], -np.inf) for u, ok in cands])
        best = np.argmax(vals, axis=0)
        u0 = np.stack([c[0] for c in cands])[best, np.arange(B)]
        f0 = vals[best, np.arange(B)]
        last = {}

        def fun(x):
            f, g = self.objective(x.reshape(B, N, self.Np), ctx, grad=True)
            last["x"], last["f"] = x.copy(), f
            # minimise the mean loss relative to the start: tol is then in nats per env
            return -float(np.sum(f - f0)) / B, -g.ravel() / B

        res = lbfgsb_unit_box(fun, u0.ravel(), self.maxiter, 2 * self.maxiter, self.tol, self.tol)
        u = np.clip(res.x.reshape(B, N, self.Np), -1.0, 1.0)
        if "x" in last and np.array_equal(last["x"], u.ravel()):
            f = last["f"]
        else:
            f = self.objective(u, ctx)[0]
        # the stacked solve can trade one env against another: no env may end worse than it began
        worse = ~(f >= f0)
        u[worse], f = u0[worse], np.where(worse, f0, f)
        self.last_solve = {
            "start": [names[i] for i in best],
            "f_start": f0,
            "f": f,
            "candidates": dict(zip(names, vals)),
            "nit": res.nit,
            "nfev": res.nfev,
            "message": res.message,
        }
        return u

    def shift(self, u_prev: np.ndarray, age: np.ndarray) -> np.ndarray:
        """Previous plan ``(B, N, Np)`` made ``age (B,)`` steps ago, re-gridded onto the present.

        New segment j gets the mean turn of the old plan over its m steps (the old plan's last
        segment held beyond its end), so the headings at the new planning points are the
        old plan's headings exactly (docs/model.md §3.3, warm start).
        """
        m, Np = self.m, self.Np
        fine = np.repeat(u_prev, m, axis=-1)
        fine = np.concatenate([fine, np.repeat(u_prev[..., -1:], Np * m, axis=-1)], axis=-1)
        k = np.clip(age, 0, Np * m)[:, None] + np.arange(Np * m)[None]  # (B, M)
        taken = np.take_along_axis(fine, k[:, None, :], axis=-1)
        return taken.reshape(*u_prev.shape[:2], Np, m).mean(axis=-1)

    # -- the objective -------------------------------------------------------------------
    def context(self, team: TeamPicture) -> dict:
        """What one solve needs from the team picture (docs/model.md §3.3): UAV starts ``pos0 (B, N, 2)``,
        ``psi0 (B, N)``, estimate ``x0`` and covariance ``P0``, the predicted target
        ``target (B, Np, 2)`` = position of ``F_m^j x0`` (j = 1..Np), and ``time``."""
        s = np.asarray(team.uav_states, dtype=float)
        x0 = np.asarray(team.estimate, dtype=float)
        P0 = np.asarray(team.covariance, dtype=float)
        tgt = np.einsum("jkl,bl->bjk", self._Fpow, x0)[..., self._pi]  # (B, Np, 2)
        # contiguous copies: the compiled objective reads them at every evaluation
        return {
            "pos0": np.ascontiguousarray(s[..., :2]),
            "psi0": np.ascontiguousarray(s[..., 2]),
            "x0": x0,
            "P0": np.ascontiguousarray(0.5 * (P0 + np.swapaxes(P0, -1, -2))),
            "target": np.ascontiguousarray(tgt),
            "time": np.asarray(team.time, dtype=float),
        }

    def path(self, u: np.ndarray, pos0: np.ndarray, psi0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """UAV positions at the planning points, ``(B, N, Np, 2)``, for plans ``u (B, N, Np)``.

        docs/model.md §1.1 at Ts resolution: ``p_{k+1} = p_k + Ts v [cos psi_k, sin psi_k]``,
        ``psi_{k+1} = psi_k + Ts omega_max u_{k // m}``. Also returns the step headings ``psi_k``.
        Any number of segments ``u (B, N, k)`` works (the rollouts fly one at a time).
        """
        u = np.ascontiguousarray(u, dtype=np.float64)
        B, N, k = u.shape
        pts, psi = np.empty((B, N, k, 2)), np.empty((B, N, k * self.m))
        path_batch(
            u,
            np.ascontiguousarray(pos0, dtype=np.float64),
            np.ascontiguousarray(psi0, dtype=np.float64),
            self._flight(),
            pts,
            psi,
        )
        return pts, psi

    def objective(
        self, u: np.ndarray, ctx: dict, grad: bool = False, parts: dict | None = None
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Planning objective per env and, if asked, its exact gradient ``df/du``.

        ``f(u) = sum_j -log det E^T P_j E - closing_weight sum_{i,j} max(0, closing_cos - cos beta_ij)^2``:
        the information of docs/model.md §3.3 less the closing cone (``beta_ij``: heading of
        UAV i relative to its line of sight to the predicted target at planning point j).
        Returns ``(f (B,), g (B, N, Np) or None)``; ``parts``, if given, receives ``info`` and
        ``penalty`` ``(B,)``. The update uses the covariance form
        ``P_{j+1} = M - K (I + J W)^-1 J K^T`` with ``M = F P_j F^T + Q``, ``K = M E``,
        ``W = E^T M E``, so only 2 x 2 systems are solved, and
        ``-log det E^T P_{j+1} E = log det (I + J W) - log det W``.
        The gradient is the exact reverse-mode derivative of this recursion. Both are one call of the
        compiled :func:`baselines.rho_objective.objective_batch` for all ``B`` envs.
        """
        u = np.ascontiguousarray(u, dtype=np.float64)
        B, N = ctx["pos0"].shape[:2]
        if u.shape != (B, N, self.Np):
            raise ValueError(f"plans u of shape {u.shape} for this context want shape {(B, N, self.Np)}")
        f, info, pen = np.empty(B), np.empty(B), np.empty(B)
        g = np.empty((B, N, self.Np) if grad else (0, 0, 0))
        c = {k: np.ascontiguousarray(ctx[k], dtype=np.float64) for k in ("pos0", "psi0", "target", "P0")}
        # the records as plain tuples of their fields (baselines.rho_objective says why)
        model = (
            self._F,
            self._Q,
            self._pi[0],
            self._pi[1],
            self._flight(),
            tuple(self.sensor),
            self._s0,
            self.closing_weight,
            self.closing_cos,
        )
        objective_batch(u, (c["pos0"], c["psi0"], c["target"], c["P0"]), model, grad, (f, info, pen, g))
        if parts is not None:
            parts["info"], parts["penalty"] = info, pen
        return f, (g if grad else None)

    # -- warm starts ------------------------------------------------------------------
    def _named_guess(self, name: str, team: TeamPicture, ctx: dict):
        B, N = ctx["pos0"].shape[:2]
        if name == "straight":
            return np.zeros((B, N, self.Np))
        if name == "pursuit":
            return self.rollout(
                ctx, lambda pos, psi, tgt, j: np.arctan2(tgt[:, None, 1] - pos[..., 1], tgt[:, None, 0] - pos[..., 0])
            )
        if name == "feedback":
            fb = self._feedback()
            if fb is None:
                return self._named_guess("pursuit", team, ctx)
            return self._feedback_guess(fb, team, ctx)
        raise ValueError(name)

    def rollout(self, ctx: dict, heading_cmd) -> np.ndarray:
        """Plan ``(B, N, Np)`` that flies ``heading_cmd(pos, psi, target, j) -> (B, N)`` over the horizon.

        Segment j turns toward the command issued at planning point j at the rate that
        reaches it in m steps (saturated at omega_max): docs/model.md §1.1 with a step of m Ts.
        """
        pos, psi = ctx["pos0"].copy(), ctx["psi0"].copy()
        tgt0 = ctx["x0"][:, self._pi]
        B, N = psi.shape
        u = np.zeros((B, N, self.Np))
        for j in range(self.Np):
            tgt = tgt0 if j == 0 else ctx["target"][:, j - 1]
            cmd = heading_cmd(pos, psi, tgt, j)
            u[..., j], pos, psi = self._fly(wrap_angle(cmd - psi) / (self.m * self._aw), pos, psi)
        return u

    def _fly(self, cmd, pos, psi):
        # one rollout segment, compiled: clip, then m steps of docs/model.md §1.1
        return fly_segment(np.ascontiguousarray(cmd, dtype=np.float64), pos, psi, self._flight())

    def _flight(self) -> tuple:
        # the PlanFlight of the attributes as they are now, as the kernels take it (a plain tuple)
        return (self.m, self._aw, self._dv)

    def _feedback(self):
        """The FeedbackGuidance behind the ``"feedback"`` warm start (None if not importable).

        Its scenario has dt = m Ts, so one decision of it spans a planning step. It is fed
        the real team picture at every decision (its latches follow the real episode); each
        rollout flies a shallow copy, so predicted pictures never set the real latches.
        """
        if self._fb is None and not self._fb_failed:
            try:
                from . import policy_class

                cls = policy_class("feedback")
            except ImportError:
                self._fb_failed = True
                return None
            coarse = replace(self.scenario, dt=self.scenario.dt * self.m)
            self._fb = cls(coarse, self.model_m, **self.feedback_params)
        return self._fb

    def _feedback_guess(self, fb, team: TeamPicture, ctx: dict) -> np.ndarray:
        """Feedback guidance (docs/model.md §3.1) rolled out over the horizon on predicted team pictures.

        Picture j: the UAVs where the rollout has flown them, the estimate ``F_m^j x0``, the
        current covariance, the time ``t + j m Ts``. The turn fraction the guidance returns
        for its step of m Ts is the one that, held for a planning step, reaches its heading
        command at the turn-rate limit (docs/model.md §1.1).
        """
        fb = copy.copy(fb)
        pos, psi = ctx["pos0"].copy(), ctx["psi0"].copy()
        B, N = psi.shape
        x = ctx["x0"]
        u = np.zeros((B, N, self.Np))
        speed = np.full((B, N, 1), self.scenario.v_cruise)
        for j in range(self.Np):
            if j > 0:
                x = x @ self._F.T
            # the real picture's track status rides along: the guidance does not read it
            picture = replace(
                team,
                uav_states=np.concatenate([pos, psi[..., None], speed], axis=-1),
                estimate=x,
                covariance=ctx["P0"],
                delta=bearing_separations(pos, x[:, self._pi]),
                time=ctx["time"] + j * self.m * self.scenario.dt,
            )
            # decide(), not act_batch(): the rollouts are not decisions to time
            u[..., j], pos, psi = self._fly(np.asarray(fb.decide(picture, None))[..., 0], pos, psi)
        return u


# -- the solver ---------------------------------------------------------------------------------
def _scipy_version() -> tuple[int, int]:
    major, minor = scipy.__version__.split(".")[:2]
    return int(major), int("".join(c for c in minor if c.isdigit()) or 0)


#: scipy releases whose ``_minimize_lbfgsb`` loop :func:`lbfgsb_unit_box` replays step for step
#: (checked against ``minimize`` in tests/test_rho.py); any other scipy goes through ``minimize``
DIRECT_LBFGSB = (1, 17) <= _scipy_version() < (1, 18)


class Solve(NamedTuple):
    """What :func:`lbfgsb_unit_box` found: ``x``, iterations ``nit``, evaluations ``nfev``, ``message``."""

    x: np.ndarray
    nit: int
    nfev: int
    message: str


def lbfgsb_unit_box(fun, x0: np.ndarray, maxiter: int, maxfun: int, ftol: float, gtol: float) -> Solve:
    """``minimize(fun, x0, jac=True, method="L-BFGS-B")`` on the box ``[-1, 1]^n``, same iterates.

    On the scipy releases of :data:`DIRECT_LBFGSB` it drives scipy's own L-BFGS-B routine
    (``_lbfgsb.setulb``) in the loop ``minimize`` runs, without its per-variable bound
    conversions and wrappers: those cost more than the solver itself on the n = B N Np (~900)
    variables of a stacked re-plan. Each point is evaluated once, as ``minimize``'s cache does,
    so the iterates, ``nit``, ``nfev`` and the result are the same bit for bit.
    """
    if not DIRECT_LBFGSB:
        n = x0.size
        res = minimize(
            fun,
            x0,
            jac=True,
            method="L-BFGS-B",
            bounds=Bounds(-np.ones(n), np.ones(n)),
            options={"maxiter": maxiter, "maxfun": maxfun, "ftol": ftol, "gtol": gtol},
        )
        return Solve(res.x, int(res.nit), int(res.nfev), str(res.message))
    from scipy.optimize import _lbfgsb
    from scipy.optimize._lbfgsb_py import status_messages, task_messages

    m, maxls = 10, 20  # minimize's defaults (maxcor, maxls)
    x = np.clip(np.asarray(x0, dtype=np.float64).ravel(), -1.0, 1.0)
    n = x.size
    x_seen = x.copy()
    f_seen, g_seen = fun(x.copy())
    nfev = 1
    low, high = np.full(n, -1.0), np.full(n, 1.0)
    nbd = np.full(n, 2, np.int32)  # both bounds
    f, g = np.array(0.0), np.zeros(n)
    wa = np.zeros(2 * m * n + 5 * n + 11 * m * m + 8 * m)
    iwa = np.zeros(3 * n, np.int32)
    task, ln_task = np.zeros(2, np.int32), np.zeros(2, np.int32)
    lsave, isave, dsave = np.zeros(4, np.int32), np.zeros(44, np.int32), np.zeros(29)
    factr = ftol / np.finfo(float).eps
    nit = 0
    while True:
        g = g.astype(np.float64)
        _lbfgsb.setulb(m, x, low, high, nbd, f, g, factr, gtol, wa, iwa, task, lsave, isave, dsave, maxls, ln_task)
        if task[0] == 3:  # the routine asks for f and g at x
            if not np.array_equal(x, x_seen):
                x_seen = x.copy()
                f_seen, g_seen = fun(x.copy())
                nfev += 1
            f, g = f_seen, np.atleast_1d(g_seen)
        elif task[0] == 1:  # a new iterate
            nit += 1
            if nit >= maxiter:
                task[0], task[1] = 5, 504
            elif nfev > maxfun:
                task[0], task[1] = 5, 502
        else:
            break
    return Solve(x, nit, nfev, status_messages[task[0]] + ": " + task_messages[task[1]])
