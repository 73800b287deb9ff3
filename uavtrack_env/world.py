"""The batched simulator: B independent tracking problems stepped together.

One step, for every env at once (no Python loop over envs):

    kinematics -> target truth -> sensors -> EIF predict + fuse -> reward

The World knows nothing of PettingZoo or SB3; the ParallelEnv (B = 1) and the VecEnv
(B > 1) are two faces over it, and the scripted policies read its team picture.
Randomness is counter-based (``models.rng``): env ``b``'s numbers depend only on its own
seed and step, so env ``b`` of a batch replays exactly what a single env seeded alike does.
"""

from __future__ import annotations

import numpy as np

from .models import filters, kinematics, rng, sensors
from .models.fim import bearing_separations
from .models.targets import TrueMotion, cv_model, singer_model, truth_in_model_order
from .rewards import position_information_logdet, team_reward
from .scenarios import Scenario

_RESET_SALT = 0x5EED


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
        t ``(B,)`` steps taken this episode; z ``(B, N, 2)`` and detected ``(B, N)``: last scan.
    """

    def __init__(self, scenario: Scenario, num_envs: int = 1):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        sc = self.scenario = scenario
        B, N = self.num_envs, self.n_uavs = int(num_envs), sc.n_uavs
        if sc.filter_model == "cv":
            self.model = cv_model(sc.dt, sc.q_cv)
        else:
            self.model = singer_model(sc.dt, sc.singer_alpha, sc.singer_sigma2)
        self.truth_motion = TrueMotion(sc.target_truth, sc.dt, q=sc.q_cv, alpha=sc.singer_alpha,
                                       sigma2=sc.singer_sigma2, schedule=sc.maneuver_schedule)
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
        self.episode = np.zeros(B, dtype=np.int64)

    # -- views -----------------------------------------------------------------
    @property
    def target_xy(self) -> np.ndarray:
        """``(B, 2)`` true target positions (a read-only view)."""
        return _readonly(self.truth[:, ::3])

    @property
    def estimate_xy(self) -> np.ndarray:
        """``(B, 2)`` estimated target positions (a read-only view)."""
        return _readonly(self.x[:, ::self.model.order])

    @property
    def estimate_vel(self) -> np.ndarray:
        """``(B, 2)`` estimated target velocities (a read-only view)."""
        return _readonly(self.x[:, 1::self.model.order])

    @property
    def truncated(self) -> np.ndarray:
        """``(B,)`` True where the episode reached the horizon."""
        return self.t >= self.scenario.n_steps

    def uav_states(self) -> np.ndarray:
        """``(B, N, 4)`` as ``[x, y, heading, speed]``."""
        return np.concatenate([self.uav_pos, self.uav_heading[..., None], self.uav_speed[..., None]], axis=-1)

    def team(self) -> dict:
        """The picture a real team shares: its own states and the fused estimate (batched)."""
        return {
            "uav_states": self.uav_states(),
            "estimate": self.x.copy(),
            "covariance": self.P.copy(),
            "delta": bearing_separations(self.uav_pos, self.estimate_xy),
            "time": self.t * self.scenario.dt,
        }

    def truth_state(self) -> np.ndarray:
        """``(B, n)`` true target states in the filter's ordering (evaluation only)."""
        return truth_in_model_order(self.truth, self.model)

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
        pos = sc.starts[None] + sc.start_jitter_xy * g[:, :2 * N].reshape(B, N, 2)
        heading = kinematics.wrap_angle(sc.uav_heading0 + sc.start_jitter_heading * g[:, 2 * N:3 * N])
        truth = np.zeros((B, 6))
        txy = np.asarray(sc.target_xy0)[None] + sc.target_jitter_xy * g[:, 3 * N:3 * N + 2]
        v0 = sc.target_velocity0
        truth[:, 0], truth[:, 3] = txy[:, 0], txy[:, 1]
        truth[:, 1], truth[:, 4] = v0[0], v0[1]
        if sc.target_truth == "maneuver":
            acc = self.truth_motion.acceleration(np.zeros(B))
            truth[:, 2], truth[:, 5] = acc[:, 0], acc[:, 1]
        counter = np.zeros(B, dtype=np.uint64)
        z, det = sensors.measure(keys, counter, pos, txy, sc.sigma_r, sc.sigma_theta, sc.max_range, sc.p_detect)
        cue = txy + sc.cue_std * g[:, 3 * N + 2:3 * N + 4]
        x, Y, P = filters.initialise(pos, z, det, self.model, sc.sigma_r, sc.sigma_theta,
                                     sc.init_vel_std, sc.init_acc_std, cue, sc.cue_std)
        self.uav_pos[idx], self.uav_heading[idx], self.uav_speed[idx] = pos, heading, sc.v_cruise
        self.truth[idx], self.x[idx], self.Y[idx], self.P[idx] = truth, x, Y, P
        self.z[idx], self.detected[idx] = z, det
        self.t[idx] = 0
        self.info_logdet[idx] = position_information_logdet(P, self.model)

    def act(self, actions: np.ndarray, on_substep=None) -> np.ndarray:
        """Apply one decision ``(B, N, 2)`` for ``action_repeat`` steps (fewer at the horizon).

        Returns the team reward summed over the steps taken. ``on_substep(world)`` is called
        after each step (the env faces use it to record tracks for rendering).
        """
        remaining = self.scenario.n_steps - int(self.t.max())
        total = np.zeros(self.num_envs)
        for _ in range(max(1, min(self.scenario.action_repeat, remaining))):
            total += self.step(actions[..., 0], actions[..., 1])
            if on_substep is not None:
                on_substep(self)
        return total

    def step(self, turn_frac: np.ndarray, speed_frac: np.ndarray) -> np.ndarray:
        """Advance every env one step of ``dt``; returns the ``(B,)`` team reward.

        ``turn_frac``, ``speed_frac``: ``(B, N)`` commands in [-1, 1] (clipped), as fractions
        of ``omega_max`` and of the speed range. Inputs are assumed validated by the caller.
        """
        sc = self.scenario
        pos, heading, speed = kinematics.step(self.uav_pos, self.uav_heading, turn_frac, speed_frac,
                                              sc.dt, sc.omega_max, sc.v_min, sc.v_max)
        counter = (self.t + 1).astype(np.uint64) * np.uint64(rng.STEP_STRIDE)
        truth = self.truth_motion.step(self.truth, self.t * sc.dt, self.keys, counter)
        z, det = sensors.measure(self.keys, counter, pos, truth[:, [0, 3]], sc.sigma_r, sc.sigma_theta,
                                 sc.max_range, sc.p_detect)
        x_pred, _, Y_pred = filters.predict(self.x, self.P, self.model)
        x, Y, P = filters.fuse(x_pred, Y_pred, pos, z, det, self.model, sc.sigma_r, sc.sigma_theta,
                               sc.min_fuse_range)
        self.uav_pos, self.uav_heading, self.uav_speed = pos, heading, speed
        self.truth, self.x, self.Y, self.P, self.z, self.detected = truth, x, Y, P, z, det
        self.t = self.t + 1
        prev = self.info_logdet
        self.info_logdet = position_information_logdet(P, self.model)
        self.last_reward = team_reward(self, prev)
        return self.last_reward
