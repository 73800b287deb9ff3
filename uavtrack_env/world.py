"""The batched simulator: B independent tracking problems stepped together.

One step, for every env at once (no Python loop over envs):

    kinematics -> target truth -> sensors -> EIF predict + fuse -> reward

A decision runs as one compiled kernel, ``_advance_envs``, that calls each model's own
per-env function (``kinematics.uav_step_one``, ``targets.truth_step_one``,
``sensors.measure_one``, ``filters.predict_one``/``track_update_one``, ``rewards.reward_one``) for
all ``action_repeat`` steps; the batched numpy functions of those modules loop over the same
per-env functions, so there is one implementation of each model. One call per decision is
what makes a lone env and a small batch fast: the per-call overhead of a dozen numpy calls
per step, not the arithmetic, dominated there. With ``threads > 1`` the batch is split into
slices run by ``_advance_threads`` on numba's thread pool; each env is still stepped alone
by the same code, so the numbers do not depend on the thread count.

The World knows nothing of PettingZoo or SB3; the ParallelEnv (B = 1) and the VecEnv
(B > 1) are two faces over it, and the scripted policies read its team picture.
Randomness is counter-based (``models.rng``): env ``b``'s numbers depend only on its own
seed and step, so env ``b`` of a batch replays exactly what a single env seeded alike does.
"""

from __future__ import annotations

import sys

import numpy as np
from numba import njit, prange

from .models import filters, kinematics, rng, sensors
from .models.filters import predict_one, track_update_one
from .models.fim import bearing_separations
from .models.kinematics import uav_step_one
from .models.sensors import measure_one
from .models.targets import TrueMotion, cv_model, singer_model, truth_in_model_order, truth_step_one
from .rewards import REWARD_CODES, info_logdet_one, position_information_logdet, reward_one
from .scenarios import Scenario

_RESET_SALT = 0x5EED


#: Order of the scenario constants in the step kernels' ``par`` array.
_PAR = (
    "dt",
    "omega_max",
    "v_min",
    "v_max",
    "sigma_r",
    "sigma_theta",
    "max_range",
    "p_detect",
    "min_fuse_range",
    "min_separation",
    "separation_penalty",
    "keepout_radius",
    "keepout_penalty",
    "reward_scale",
)


@njit(cache=True, error_model="numpy")
def _advance_envs(
    b0,
    b1,
    n_steps,
    actions,
    pos,
    heading,
    speed,
    truth,
    x,
    P,
    Y,
    z,
    detected,
    t,
    keys,
    info_logdet,
    last_reward,
    track,
    nis_buf,
    total,
    kdims,
    F_true,
    L_true,
    schedule,
    dims,
    F,
    Q,
    codes,
    par,
    tpar,
):
    """``n_steps`` steps of envs ``b0 .. b1 - 1``, updating the state arrays in place.

    ``actions`` ``(B, N, 2)``; ``codes = (truth motion, reward, x index, y index)``; ``par``: the
    scenario constants in :data:`_PAR` order; ``tpar``: the track options
    (``filters.track_params``), ``track``/``nis_buf`` the track status. ``total`` gets each
    env's summed reward.
    """
    N = heading.shape[1]
    n = x.shape[1]
    truth_code, reward_code, pi, pj = codes[0], codes[1], codes[2], codes[3]
    dt, omega_max, v_min, v_max = par[0], par[1], par[2], par[3]
    sigma_r, sigma_theta, max_range, p_detect, min_fuse_range = par[4], par[5], par[6], par[7], par[8]
    min_sep, sep_pen, keep_r, keep_pen, scale = par[9], par[10], par[11], par[12], par[13]
    a, inv_st2 = 1.0 / sigma_r**2, 1.0 / sigma_theta**2
    L, Linv, FP = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    x_pred, P_pred, Y_pred, x_lin = np.empty(n), np.empty((n, n)), np.empty((n, n)), np.empty(n)
    use2 = np.empty(N, dtype=np.bool_)
    new_truth, truth_noise, scan_noise = np.empty(6), np.empty(2 * len(kdims)), np.empty(2 * N)
    stride = np.uint64(rng.STEP_STRIDE)
    for b in range(b0, b1):
        # one view of each env's rows for all its steps: every view costs a reference count
        pos_b, hd_b, sp_b, tr_b, act_b = pos[b], heading[b], speed[b], truth[b], actions[b]
        x_b, P_b, Y_b, z_b, det_b, tk_b, nis_b = x[b], P[b], Y[b], z[b], detected[b], track[b], nis_buf[b]
        tot = 0.0
        for _ in range(n_steps):
            for i in range(N):
                pos_b[i, 0], pos_b[i, 1], hd_b[i], sp_b[i] = uav_step_one(
                    pos_b[i, 0], pos_b[i, 1], hd_b[i], act_b[i, 0], act_b[i, 1], dt, omega_max, v_min, v_max
                )
            counter = np.uint64(t[b] + 1) * stride
            truth_step_one(
                truth_code,
                kdims,
                F_true,
                L_true,
                schedule,
                dt,
                tr_b,
                t[b] * dt,
                keys[b],
                counter,
                new_truth,
                truth_noise,
            )
            for q in range(6):
                tr_b[q] = new_truth[q]
            measure_one(
                keys[b],
                counter,
                pos_b,
                tr_b[0],
                tr_b[3],
                sigma_r,
                sigma_theta,
                max_range,
                p_detect,
                z_b,
                det_b,
                scan_noise,
            )
            predict_one(dims, x_b, P_b, F, Q, x_pred, P_pred, Y_pred, L, Linv, FP)
            track_update_one(
                dims,
                x_pred,
                P_pred,
                Y_pred,
                pos_b,
                z_b,
                det_b,
                pi,
                pj,
                a,
                inv_st2,
                min_fuse_range,
                tpar,
                tk_b,
                nis_b,
                x_b,
                Y_b,
                P_b,
                L,
                Linv,
                x_lin,
                use2,
            )
            t[b] += 1
            prev, info_logdet[b] = info_logdet[b], info_logdet_one(P_b, pi, pj)
            last_reward[b] = reward_one(
                reward_code,
                info_logdet[b],
                prev,
                x_b,
                pi,
                pj,
                pos_b,
                tr_b,
                a,
                inv_st2,
                min_sep,
                sep_pen,
                keep_r,
                keep_pen,
                scale,
            )
            tot += last_reward[b]
        total[b] = tot


@njit(cache=True, error_model="numpy", parallel=True)
def _advance_threads(
    n_chunks,
    n_steps,
    actions,
    pos,
    heading,
    speed,
    truth,
    x,
    P,
    Y,
    z,
    detected,
    t,
    keys,
    info_logdet,
    last_reward,
    track,
    nis_buf,
    total,
    kdims,
    F_true,
    L_true,
    schedule,
    dims,
    F,
    Q,
    codes,
    par,
    tpar,
):
    """:func:`_advance_envs` on ``n_chunks`` contiguous slices of the batch, one per thread."""
    B = heading.shape[0]
    for c in prange(n_chunks):
        _advance_envs(
            c * B // n_chunks,
            (c + 1) * B // n_chunks,
            n_steps,
            actions,
            pos,
            heading,
            speed,
            truth,
            x,
            P,
            Y,
            z,
            detected,
            t,
            keys,
            info_logdet,
            last_reward,
            track,
            nis_buf,
            total,
            kdims,
            F_true,
            L_true,
            schedule,
            dims,
            F,
            Q,
            codes,
            par,
            tpar,
        )


def _readonly(view: np.ndarray) -> np.ndarray:
    # views of the state arrays: cheap, and callers cannot corrupt the World through them
    view.flags.writeable = False
    return view


class World:
    """Batched state of ``num_envs`` copies of one scenario.

    Arrays (B envs, N UAVs, n filter states):
        uav_pos ``(B, N, 2)``, uav_heading ``(B, N)``, uav_speed ``(B, N)``;
        truth ``(B, 6)`` as ``[x, vx, ax, y, vy, ay]``;
        x ``(B, n)``, P and Y ``(B, n, n)``: the fused estimate, covariance, information;
        t ``(B,)`` steps taken this episode; z ``(B, N, 2)`` and detected ``(B, N)``: last scan;
        track_status ``(B, filters.N_STATUS)`` and nis_window ``(B, W, 2)``: the track status.

    Steps and resets update these arrays in place: copy what you keep (``team()``,
    ``truth_state()`` and the env faces' observations and infos are copies already).

    ``threads``: CPU threads a step may use (worth it from a few hundred envs; on 2 cores a
    learner's own work suffers from a second busy thread, so training defaults to 1).
    """

    def __init__(self, scenario: Scenario, num_envs: int = 1, threads: int = 1):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if not isinstance(threads, (int, np.integer)) or isinstance(threads, bool) or threads < 1:
            raise ValueError(f"threads must be a positive integer, got {threads!r}")
        #: CPU threads a step may use (envs split into that many slices); any value gives the same numbers
        self.threads = int(threads)
        sc = self.scenario = scenario
        B, N = self.num_envs, self.n_uavs = int(num_envs), sc.n_uavs
        if sc.filter_model == "cv":
            self.model = cv_model(sc.dt, sc.q_cv)
        else:
            self.model = singer_model(sc.dt, sc.singer_alpha, sc.singer_sigma2)
        self.truth_motion = TrueMotion(
            sc.target_truth,
            sc.dt,
            q=sc.q_cv,
            alpha=sc.singer_alpha,
            sigma2=sc.singer_sigma2,
            schedule=sc.maneuver_schedule,
        )
        n = self.model.dim
        self.uav_pos = np.zeros((B, N, 2))
        self.uav_heading = np.zeros((B, N))
        self.uav_speed = np.zeros((B, N))
        self.truth = np.zeros((B, 6))
        self.x = np.zeros((B, n))
        self.P = np.tile(np.eye(n), (B, 1, 1))
        self.Y = np.tile(np.eye(n), (B, 1, 1))
        self.z = np.zeros((B, N, 2))
        self.detected = np.zeros((B, N), dtype=bool)
        self.t = np.zeros(B, dtype=np.int64)
        self.info_logdet = np.zeros(B)
        self.last_reward = np.zeros(B)
        self.keys = rng.keys_from_seeds([None] * B)
        #: ``(B, filters.N_STATUS)`` int64 track status (columns ``filters.ST_*``; see ``team()``)
        self.track_status = np.zeros((B, filters.N_STATUS), dtype=np.int64)
        #: ``(B, W, 2)`` the windowed NIS test's (NIS, dof) per step with a scan
        self.nis_window = np.zeros((B, sc.track_nis_window, 2))
        # the scenario's constants as the step kernels take them, fixed at construction like the models
        consts = {**{k: getattr(sc, k) for k in _PAR}, "min_fuse_range": max(sc.min_fuse_range, 0.0)}
        self._par = np.array([float(consts[k]) for k in _PAR])
        i, j = self.model.pos_idx
        m = self.truth_motion
        self._codes = np.array([m.code, REWARD_CODES[sc.reward], i, j], dtype=np.int64)
        self._tpar = sc.track_params()
        self._models = (m.kdims, m.F_axis, m.L_axis, m.schedule, filters.dims(n), self.model.F, self.model.Q)
        self.episode = np.zeros(B, dtype=np.int64)
        #: ``(B,)`` True once an env has been reset: the arrays above are placeholders before that
        self.started = np.zeros(B, dtype=bool)
        self._all_started = False

    # -- views -----------------------------------------------------------------
    @property
    def target_xy(self) -> np.ndarray:
        """``(B, 2)`` true target positions (a read-only view)."""
        return _readonly(self.truth[:, ::3])

    @property
    def estimate_xy(self) -> np.ndarray:
        """``(B, 2)`` estimated target positions (a read-only view)."""
        return _readonly(self.x[:, :: self.model.order])

    @property
    def estimate_vel(self) -> np.ndarray:
        """``(B, 2)`` estimated target velocities (a read-only view)."""
        return _readonly(self.x[:, 1 :: self.model.order])

    @property
    def truncated(self) -> np.ndarray:
        """``(B,)`` True where the episode reached the horizon."""
        return self.t >= self.scenario.n_steps

    def uav_states(self) -> np.ndarray:
        """``(B, N, 4)`` as ``[x, y, heading, speed]``."""
        return np.concatenate([self.uav_pos, self.uav_heading[..., None], self.uav_speed[..., None]], axis=-1)

    def team(self) -> dict:
        """The picture a real team shares: its own states, the fused estimate and its track status (batched).

        Track status, per env (``(B,)`` arrays; docs/model.md §6.6): ``track_age`` steps since
        the track started (reset) or was restarted after repeated gating; ``steps_since_detection``
        steps since the last fused scan (a track started from the cue counts from before the
        episode); ``gated_scans`` scans refused by the validation gate; ``track_reinits``
        (re-)initialisations from the scans (converted updates of a wide prior, and restarts);
        ``iterated_updates`` steps updated by the iterated EKF; ``track_consistent`` False while the
        windowed NIS test rejects the track.
        """
        ts = self.track_status
        return {
            "uav_states": self.uav_states(),
            "estimate": self.x.copy(),
            "covariance": self.P.copy(),
            "delta": bearing_separations(self.uav_pos, self.estimate_xy),
            "time": self.t * self.scenario.dt,
            "track_age": ts[:, filters.ST_AGE].copy(),
            "steps_since_detection": ts[:, filters.ST_SINCE].copy(),
            "gated_scans": ts[:, filters.ST_GATED].copy(),
            "track_reinits": ts[:, filters.ST_REINIT].copy(),
            "iterated_updates": ts[:, filters.ST_ITERATED].copy(),
            "track_consistent": ts[:, filters.ST_INCONSISTENT] == 0,
        }

    def truth_state(self) -> np.ndarray:
        """``(B, n)`` true target states in the filter's ordering (a copy; evaluation only)."""
        return truth_in_model_order(self.truth, self.model).copy()

    # -- dynamics ----------------------------------------------------------------
    def reset(self, seeds=None, mask=None) -> None:
        """Start new episodes in the envs selected by ``mask`` (all by default).

        ``seeds``: one int (or None) per selected env, fixing its stream; ``None`` as a
        whole continues each env's stream with a new episode key (fresh entropy for an
        env never seeded).
        """
        sc, N = self.scenario, self.n_uavs
        idx = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        if len(idx) == 0:
            return
        if seeds is not None:
            if len(seeds) != len(idx):
                raise ValueError(f"got {len(seeds)} seeds for {len(idx)} envs")
            self.keys[idx] = rng.keys_from_seeds(list(seeds))
            self.episode[idx] = 0
        else:
            self.episode[idx] += 1
            self.keys[idx] = rng.derive_keys(self.keys[idx], self.episode[idx])
        keys = self.keys[idx]
        B = len(idx)
        g = rng.normal(rng.derive_keys(keys, _RESET_SALT), np.zeros(B, dtype=np.uint64), 3 * N + 4)
        pos = sc.starts[None] + sc.start_jitter_xy * g[:, : 2 * N].reshape(B, N, 2)
        heading = kinematics.wrap_angle(sc.uav_heading0 + sc.start_jitter_heading * g[:, 2 * N : 3 * N])
        truth = np.zeros((B, 6))
        txy = np.asarray(sc.target_xy0)[None] + sc.target_jitter_xy * g[:, 3 * N : 3 * N + 2]
        v0 = sc.target_velocity0
        truth[:, 0], truth[:, 3] = txy[:, 0], txy[:, 1]
        truth[:, 1], truth[:, 4] = v0[0], v0[1]
        if sc.target_truth == "maneuver":
            acc = self.truth_motion.acceleration(np.zeros(B))
            truth[:, 2], truth[:, 5] = acc[:, 0], acc[:, 1]
        counter = np.zeros(B, dtype=np.uint64)
        z, det = sensors.measure(keys, counter, pos, txy, sc.sigma_r, sc.sigma_theta, sc.max_range, sc.p_detect)
        cue = txy + sc.cue_std * g[:, 3 * N + 2 : 3 * N + 4]
        x, Y, P = filters.initialise(
            pos, z, det, self.model, sc.sigma_r, sc.sigma_theta, sc.init_vel_std, sc.init_acc_std, cue, sc.cue_std
        )
        self.uav_pos[idx], self.uav_heading[idx], self.uav_speed[idx] = pos, heading, sc.v_cruise
        self.truth[idx], self.x[idx], self.Y[idx], self.P[idx] = truth, x, Y, P
        self.z[idx], self.detected[idx] = z, det
        self.t[idx] = 0
        self.info_logdet[idx] = position_information_logdet(P, self.model)
        self.track_status[idx] = 0
        self.track_status[idx, filters.ST_SINCE] = np.where(det.any(axis=1), 0, 1)
        self.nis_window[idx] = 0.0
        self.started[idx] = True

    def act(self, actions: np.ndarray, on_substep=None) -> np.ndarray:
        """Apply one decision ``(B, N, 2)`` for ``action_repeat`` steps (fewer at the horizon).

        Returns the team reward summed over the steps taken. ``on_substep(world)`` is called
        after each step (the env faces use it to record tracks for rendering).
        """
        actions = self._check_actions(actions)
        remaining = self.scenario.n_steps - int(self.t.max())
        n = max(1, min(self.scenario.action_repeat, remaining))
        if on_substep is None:
            return self._advance(actions, n)
        total = np.zeros(self.num_envs)
        for _ in range(n):
            total += self._advance(actions, 1)
            on_substep(self)
        return total

    def _check_actions(self, actions) -> np.ndarray:
        """``(B, N, 2)`` finite real actions as contiguous float64; ``ValueError`` naming env and UAV.

        The batched path (policies, the leaderboard) gets the same checks as the env faces:
        a NaN would otherwise fly the UAVs to NaN positions and score as a number.
        """
        shape = (self.num_envs, self.n_uavs, 2)
        # the common case costs one isfinite pass: it runs on every decision of every face
        if (
            self._all_started
            and type(actions) is np.ndarray
            and actions.dtype == np.float64
            and actions.shape == shape
            and actions.flags.c_contiguous
            and np.isfinite(actions).all()
        ):
            return actions
        if not self.started.all():
            b = int(np.flatnonzero(~self.started)[0])
            raise RuntimeError(f"env {b} of the World was never reset: call reset() before stepping")
        self._all_started = True
        arr = np.asarray(actions)
        if arr.dtype.kind not in "iuf":
            raise ValueError(f"actions must be a real numeric array of shape {shape}, got dtype {arr.dtype}")
        if arr.shape != shape:
            raise ValueError(f"actions must have shape {shape} = (num_envs, n_uavs, 2), got {arr.shape}")
        arr = np.ascontiguousarray(arr, dtype=np.float64)
        finite = np.isfinite(arr).all(axis=-1)
        if not finite.all():
            b, i = (int(k[0]) for k in np.nonzero(~finite))
            raise ValueError(f"action for env {b}, uav_{i} must be finite, got {arr[b, i].tolist()}")
        return arr

    def step(self, turn_frac: np.ndarray, speed_frac: np.ndarray) -> np.ndarray:
        """Advance every env one step of ``dt``; returns the ``(B,)`` team reward.

        ``turn_frac``, ``speed_frac``: ``(B, N)`` commands in [-1, 1] (clipped), as fractions
        of ``omega_max`` and of the speed range. NaN, inf and non-numeric input raise.
        """
        shape = (self.num_envs, self.n_uavs)
        actions = np.stack([np.broadcast_to(turn_frac, shape), np.broadcast_to(speed_frac, shape)], axis=-1)
        return self._advance(self._check_actions(actions), 1)

    def _advance(self, actions: np.ndarray, n_steps: int) -> np.ndarray:
        # in place, as reset() does: a fresh copy of every array per step cost more than the
        # step itself for a small batch
        state = (
            self.uav_pos,
            self.uav_heading,
            self.uav_speed,
            self.truth,
            self.x,
            self.P,
            self.Y,
            self.z,
            self.detected,
            self.t,
            self.keys,
            self.info_logdet,
            np.empty(self.num_envs),
            self.track_status,
            self.nis_window,
            np.empty(self.num_envs),
        )
        chunks = min(self.threads, self.num_envs)
        if chunks > 1:
            torch = sys.modules.get("torch")
            before = torch.get_num_threads() if torch is not None else None
            _advance_threads(chunks, n_steps, actions, *state, *self._models, self._codes, self._par, self._tpar)
            # numba's OpenMP layer shares the OpenMP runtime with PyTorch, and starting its
            # pool resets the thread count: keep the one a learner set
            if torch is not None and torch.get_num_threads() != before:
                torch.set_num_threads(before)
        else:
            _advance_envs(0, self.num_envs, n_steps, actions, *state, *self._models, self._codes, self._par, self._tpar)
        last, total = state[-4], state[-1]
        self.last_reward = last
        return total
