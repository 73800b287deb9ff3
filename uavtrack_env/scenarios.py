"""Scenarios: plain dataclasses describing one tracking problem (docs/model.md §5).

Copy one and change it::

    from dataclasses import replace
    from uavtrack_env import scenarios
    sc = replace(scenarios.get("paper-3uav"), sigma_theta=np.deg2rad(0.5), p_detect=0.9)

Every field is validated when the object is built (also by ``dataclasses.replace``),
so an impossible scenario fails with a ``ValueError`` naming the field and value.
"""

from __future__ import annotations

import difflib
import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import TYPE_CHECKING

import numpy as np

from .models.sensors import MAX_UAVS, SENSOR_TABLE, filter_refusal, team_sensors
from .models.targets import FILTER_TABLE, TRUTH_TABLE
from .rewards import REWARD_TABLE

if TYPE_CHECKING:
    from .models.tracking import TrackParams

DEG = math.pi / 180.0

#: Scripted acceleration of the paper's manoeuvring target (docs/model.md §1.2): (t0, t1, ax, ay).
PAPER_MANEUVER = ((200.0, 550.0, 0.075, -0.075), (550.0, 1000.0, -0.15, 0.15))


def __getattr__(name):
    # the valid names come from the variant tables when asked for, so a variant registered later
    # (rewards.REWARD_TABLE, targets.TRUTH_TABLE, targets.FILTER_TABLE) is accepted at once
    tables = {"REWARDS": REWARD_TABLE, "TRUTHS": TRUTH_TABLE, "FILTERS": FILTER_TABLE, "SENSORS": SENSOR_TABLE}
    if name in tables:
        return tables[name].names
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _sensor_field(sensor, scenario_name):
    # Scenario.sensor as the World reads it: a name, or a tuple of names (one per UAV) where they
    # differ. A list, or "a,b,c" from the command line, becomes that tuple; a tuple of one name
    # repeated becomes the name, so a uniform team flies the one-entry path whatever way it was said
    if isinstance(sensor, str) and "," in sensor:
        sensor = tuple(s.strip() for s in sensor.split(","))
    if isinstance(sensor, (list, tuple)):
        if not sensor or not all(isinstance(s, str) for s in sensor):
            raise ValueError(
                f"scenario {scenario_name!r}: sensor={sensor!r} must be an entry name or a sequence of one name per UAV"
            )
        sensor = tuple(sensor)
        return sensor[0] if len(set(sensor)) == 1 else sensor
    return sensor


def default_starts(n_uavs: int) -> tuple[tuple[float, float], ...]:
    """UAV starts of docs/model.md §5: a line through the origin perpendicular to the line of sight.

    N = 2 at (-2000, 2000) and (2000, -2000); otherwise 3000 m apart along (1, -1),
    centred on the origin (N = 3, 4 match the paper's table).
    """
    n = n_uavs
    step = 4000.0 if n == 2 else 3000.0
    return tuple(((i - (n - 1) / 2.0) * step, -(i - (n - 1) / 2.0) * step) for i in range(n))


#: Float fields that may be ``inf`` (switching something off); every other one must be finite.
_MAY_BE_INF = ("max_range", "fov", "track_init_index", "track_iterate_index", "comm_range")
#: Steps in one episode at most (see ``validate``: the evaluation records every step)
MAX_STEPS = 1_000_000
#: The windowed NIS test's length at most [steps] (it is allocated per env)
MAX_NIS_WINDOW = 10_000
#: The longest message delay [steps]: each env keeps this many steps of scans (and each UAV
#: re-runs its filter over them, docs/model.md §8.3), so the bound caps both memory and work
MAX_COMM_DELAY = 50
#: |x|, |y| of any start [m]: 1e8 m, far beyond any sensor, keeps squared ranges inside float64's exact integers
MAX_POSITION = 1e8
#: |a| per axis of a scripted manoeuvre [m/s²] (100 g)
MAX_ACCELERATION = 1e3

#: Magnitude limits. Their squares and inverse squares (the filter's information 1/σ², its
#: covariance σ², q·dt³) stay far inside float64, so a reset never overflows to inf or NaN
#: (tests/test_scenarios.py resets and steps at both ends); every real sensor, target and
#: prior lies well inside them.
_BOUNDS = {
    "dt": (1e-3, 1e3),
    "horizon": (1e-3, 1e8),
    "sigma_r": (1e-6, 1e9),
    "sigma_theta": (1e-9, math.pi),
    "cue_std": (1e-6, 1e9),
    "init_vel_std": (1e-6, 1e6),
    "init_acc_std": (1e-6, 1e6),
    "q_cv": (0.0, 1e6),
    "singer_sigma2": (0.0, 1e6),
    "singer_alpha": (1e-6, 1e3),
    "v_min": (0.0, 1e5),
    "v_max": (1e-6, 1e5),
    "v_cruise": (0.0, 1e5),
    "omega_max": (1e-9, 1e3),
    "target_speed": (0.0, 1e5),
    "start_jitter_xy": (0.0, 1e9),
    "target_jitter_xy": (0.0, 1e9),
    "reward_scale": (-1e12, 1e12),
    "separation_penalty": (0.0, 1e12),
    "keepout_penalty": (0.0, 1e12),
    "min_separation": (0.0, 1e9),
    "keepout_radius": (0.0, 1e9),
    "arrival_radius": (0.0, 1e9),
    "arrival_slack": (0.0, 10.0),
    "arrival_grace": (0.0, 1e8),
    "arrival_closing": (0.0, 1.0),
    "arrival_penalty": (0.0, 1e12),
    "min_fuse_range": (0.0, 1e9),
}


@dataclass(frozen=True)
class Scenario:
    """One cooperative tracking problem. Units: m, s, rad.

    Groups of fields: the team (``n_uavs`` ... ``omega_max``), random starts
    (``*_jitter``, zero = the deterministic paper starts), the target truth and the
    filter's model, the sensors, the filter's initialisation, the reward, and the
    decision interval (``action_repeat`` simulation steps per action).
    """

    name: str = "custom"
    n_uavs: int = 2
    dt: float = 1.0
    horizon: float = 1500.0
    # team
    uav_starts: tuple | None = None  # ((x, y), ...); None -> default_starts(n_uavs)
    uav_heading0: float = 45 * DEG
    v_cruise: float = 110.0
    v_min: float = 70.0
    v_max: float = 130.0
    omega_max: float = 3 * DEG
    # random starts (seeded by reset); zero keeps the paper's deterministic starts
    start_jitter_xy: float = 0.0
    start_jitter_heading: float = 0.0
    target_jitter_xy: float = 0.0
    # target truth and the filter's motion model
    target_truth: str = "cv"
    target_xy0: tuple = (80_000.0, 80_000.0)
    target_speed: float = 6.0
    target_heading: float = 90 * DEG
    target_v0: tuple | None = None  # overrides speed/heading when given
    q_cv: float = 0.01
    filter_model: str = "cv"
    singer_alpha: float = 0.9
    singer_sigma2: float = 0.66
    maneuver_schedule: tuple = PAPER_MANEUVER
    truth_params: dict = field(default_factory=dict)  # {name: value} of the target_truth entry's parameters
    # sensors
    sensor: str | tuple = "range_bearing"  # an entry of the sensor table (models/sensors.py), or one per UAV
    sensor_params: dict = field(default_factory=dict)  # {name: value} of the sensor entry's parameters
    sigma_r: float = 10.0
    sigma_theta: float = 0.1 * DEG
    max_range: float = math.inf
    p_detect: float = 1.0
    fov: float = math.inf  # field of view, full angle about the heading [rad]; inf (or >= 2 pi) = all round
    # the network (docs/model.md §8): which scans and states reach which UAV. The defaults are a
    # perfect network (one fused filter, today's numbers); any other value gives each UAV a filter
    comm_range: float = math.inf  # a message crosses a link no longer than this [m]; inf = unlimited
    p_link: float = 1.0  # probability that one directed message of one step is delivered
    comm_delay: int = 0  # steps a delivered message takes (at most MAX_COMM_DELAY)
    # filter initialisation and guards
    init_vel_std: float = 15.0
    init_acc_std: float = 1.0
    cue_std: float = 5_000.0
    min_fuse_range: float = 100.0
    # track management (docs/model.md §6): each step acts only where the prior is wide,
    # eta = lambda_max(P_pos) / (range * sigma_r) above track_iterate_index, or after a coast
    track_init_index: float = 10.0  # eta above this: initiate from the scans (converted update); inf = never
    track_iterate_index: float = 1.0  # eta above this: gate and iterate the update; inf = never
    track_iterations: int = 5  # Gauss-Newton passes of the iterated update (1 = the single update)
    track_gate: float = 0.999  # chi-square(2) validation gate probability (1 = no gate)
    track_gate_coast: int = 10  # also gate from this step on since the last fused scan
    track_reinit_gated: int = 3  # restart the track after this many consecutive all-gated steps
    track_nis_window: int = 20  # steps with scans in the windowed NIS consistency test
    track_nis_level: float = 0.999  # its one-sided chi-square level
    # reward
    reward: str = "info_gain"
    reward_params: dict = field(default_factory=dict)  # {name: value} of the reward entry's parameters
    reward_scale: float = 1.0
    min_separation: float = 0.0
    separation_penalty: float = 1.0
    keepout_radius: float = 0.0
    keepout_penalty: float = 1.0
    # the rule a benchmark task scores from the truth (never read by the simulator or the reward):
    # no UAV closer to the true target than ``standoff`` [m]; 0 = no rule (baselines.tasks sets it)
    standoff: float = 0.0
    # the arrival rule (docs/model.md §4.4; baselines.tasks sets it): UAV i must stay inside the
    # closing corridor c_i(t) = max(arrival_radius, (1 + arrival_slack) r_i(0)
    # - arrival_closing * v_cruise * max(0, t - arrival_grace)) about the true target, r_i(0) its
    # range at reset; arrival_radius = 0 = no rule. ``arrival_penalty`` (reward per UAV, step and
    # km outside the corridor, 0 = off) is the one part the reward reads: a training signal
    arrival_radius: float = 0.0
    arrival_slack: float = 0.35
    arrival_grace: float = 400.0
    arrival_closing: float = 0.5
    arrival_penalty: float = 0.0
    # decisions
    action_repeat: int = 1
    # observation layout: None = partner blocks follow N; K = K padded partner slots + a presence
    # mask (observations.py), the same length for any N <= K + 1
    max_partners: int | None = None
    extra: dict = field(default_factory=dict)  # free-form notes; not read by the simulator

    def __post_init__(self):
        def floats(name, nested):
            v = getattr(self, name)
            if v is None:
                return None
            try:
                if isinstance(v, (str, bytes)) or (not nested and any(isinstance(c, (str, bytes, bool)) for c in v)):
                    raise TypeError
                if nested and any(
                    isinstance(row, (str, bytes)) or any(isinstance(c, (str, bytes, bool)) for c in row) for row in v
                ):
                    raise TypeError
                return tuple(tuple(float(c) for c in row) for row in v) if nested else tuple(float(c) for c in v)
            except (TypeError, ValueError):
                raise ValueError(
                    f"scenario {self.name!r}: {name}={v!r} must be "
                    + ("a sequence of number sequences" if nested else "a sequence of numbers")
                ) from None

        # frozen: a World and every policy read one Scenario, so no field may change under them
        # (dataclasses.replace makes a changed copy, validated again); the normalised sequences
        # are set once here, before anyone holds the object
        for name, nested in (("uav_starts", True), ("target_xy0", False), ("target_v0", False)):
            object.__setattr__(self, name, floats(name, nested))
        object.__setattr__(self, "maneuver_schedule", floats("maneuver_schedule", True))
        object.__setattr__(self, "sensor", _sensor_field(self.sensor, self.name))
        for name in PARAM_FIELDS.values():
            v = getattr(self, name)
            if not isinstance(v, Mapping) or not all(isinstance(k, str) for k in v):
                raise ValueError(f"scenario {self.name!r}: {name}={v!r} must be a dict of parameter names to numbers")
            object.__setattr__(self, name, dict(sorted(v.items())))  # a copy: nobody else holds it
        self.validate()

    # -- derived -------------------------------------------------------------
    @property
    def n_steps(self) -> int:
        """Simulation steps in one episode."""
        return int(round(self.horizon / self.dt))

    @property
    def sensors(self) -> tuple[str, ...]:
        """The sensor entry of each UAV (``sensor`` for the whole team, or its per-UAV names)."""
        return team_sensors(self.sensor, self.n_uavs)

    @property
    def mixed_sensors(self) -> bool:
        """True where the UAVs carry different sensors (``sensor`` a per-UAV tuple)."""
        return isinstance(self.sensor, tuple)

    @property
    def networked(self) -> bool:
        """True where the network is not perfect (a finite ``comm_range``, ``p_link < 1`` or a
        ``comm_delay``): each UAV then keeps its own filter (docs/model.md §8)."""
        return math.isfinite(self.comm_range) or self.p_link < 1.0 or self.comm_delay > 0

    @property
    def starts(self) -> np.ndarray:
        """``(N, 2)`` UAV start positions."""
        return np.asarray(self.uav_starts if self.uav_starts is not None else default_starts(self.n_uavs))

    @property
    def target_velocity0(self) -> np.ndarray:
        """Initial target velocity ``(vx, vy)``."""
        if self.target_v0 is not None:
            return np.asarray(self.target_v0)
        return self.target_speed * np.array([math.cos(self.target_heading), math.sin(self.target_heading)])

    def track_params(self) -> TrackParams:
        """The track-management constants as the filter kernels take them (``tracking.track_params``)."""
        from .models import tracking

        return tracking.track_params(
            init_index=self.track_init_index,
            iterate_index=self.track_iterate_index,
            iterations=self.track_iterations,
            gate=self.track_gate,
            gate_coast=self.track_gate_coast,
            reinit_gated=self.track_reinit_gated,
            nis_level=self.track_nis_level,
            vel_std=self.init_vel_std,
            acc_std=self.init_acc_std,
        )

    def to_dict(self) -> dict:
        """A JSON-friendly copy of every field (``inf``, meaning "off", as ``None``)."""
        d = asdict(self)
        for name in _MAY_BE_INF:
            if math.isinf(d[name]):
                d[name] = None
        return d

    # -- checks --------------------------------------------------------------
    def validate(self) -> None:
        """Raise ``ValueError`` naming the first impossible field."""

        def bad(name, why):
            raise ValueError(f"scenario {self.name!r}: {name}={getattr(self, name)!r} {why}")

        # types first, for every numeric field (a new field gets them by its default's type):
        # a string or bool where a number belongs would otherwise fail later as a TypeError
        if not isinstance(self.name, str):
            bad("name", "must be a string")
        if not isinstance(self.extra, dict):
            bad("extra", "must be a dict")
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(f.default, bool) or not isinstance(f.default, (int, float)):
                continue
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                bad(f.name, "must be a number")
            if isinstance(f.default, int) and not isinstance(v, (int, np.integer)):
                bad(f.name, "must be an integer")
            if math.isnan(v) or (math.isinf(v) and f.name not in _MAY_BE_INF):
                bad(f.name, "must be finite" + (" or inf" if f.name in _MAY_BE_INF else ""))
        for name, (lo, hi) in _BOUNDS.items():
            if not lo <= getattr(self, name) <= hi:
                bad(
                    name,
                    f"is outside [{lo:g}, {hi:g}] (beyond it the filter's 1/σ², σ² or q·dt³ "
                    "leave float64's safe range)",
                )

        if (
            not isinstance(self.n_uavs, (int, np.integer))
            or isinstance(self.n_uavs, bool)
            or not 1 <= self.n_uavs <= MAX_UAVS
        ):
            bad("n_uavs", f"must be an integer in [1, {MAX_UAVS}]")
        for name in (
            "dt",
            "horizon",
            "v_max",
            "omega_max",
            "sigma_r",
            "sigma_theta",
            "init_vel_std",
            "init_acc_std",
            "cue_std",
            "singer_alpha",
            "max_range",
            "fov",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating, np.integer)) and v > 0 and not math.isnan(v)):
                bad(name, "must be a positive number")
        for name in (
            "v_min",
            "v_cruise",
            "q_cv",
            "singer_sigma2",
            "start_jitter_xy",
            "start_jitter_heading",
            "target_jitter_xy",
            "min_fuse_range",
            "min_separation",
            "separation_penalty",
            "keepout_radius",
            "keepout_penalty",
            "target_speed",
            "standoff",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating, np.integer)) and math.isfinite(v) and v >= 0):
                bad(name, "must be a finite number >= 0")
        for name in ("dt", "horizon", "v_cruise", "v_max", "omega_max", "sigma_r", "sigma_theta"):
            if not math.isfinite(getattr(self, name)):
                bad(name, "must be finite")
        if not self.v_min <= self.v_cruise <= self.v_max:
            bad("v_cruise", f"must lie in [v_min={self.v_min}, v_max={self.v_max}]")
        if self.n_steps < 1:
            bad("horizon", f"must cover at least one step of dt={self.dt}")
        if self.n_steps > MAX_STEPS:
            bad(
                "horizon",
                f"gives {self.n_steps} steps of dt={self.dt}, more than {MAX_STEPS}: an evaluated episode "
                f"records ~140 B a step, so that bounds one episode to ~{MAX_STEPS * 140 / 2**20:.0f} MiB",
            )
        if self.track_nis_window > MAX_NIS_WINDOW:
            bad(
                "track_nis_window",
                f"must be at most {MAX_NIS_WINDOW} steps: every env keeps 16 B a step of it "
                f"({MAX_NIS_WINDOW * 16 * 4096 / 2**20:.0f} MiB for 4096 envs at the bound)",
            )
        if abs(self.horizon / self.dt - self.n_steps) > 1e-9 * max(1, self.n_steps):
            bad("horizon", f"must be a whole number of steps of dt={self.dt} (nearest: {self.n_steps * self.dt:g})")
        if not 0.0 < self.p_detect <= 1.0:
            bad("p_detect", "must lie in (0, 1]")
        if not 0.0 <= self.p_link <= 1.0:
            bad("p_link", "must lie in [0, 1] (a message's delivery probability)")
        if not self.comm_range >= 0.0:
            bad("comm_range", "must be >= 0 [m] (inf: unlimited)")
        if not 0 <= self.comm_delay <= MAX_COMM_DELAY:
            bad(
                "comm_delay",
                f"must be an integer in [0, {MAX_COMM_DELAY}] steps: the filters keep {MAX_COMM_DELAY} "
                "steps of scans to fold a late message in",
            )
        if (
            not isinstance(self.action_repeat, (int, np.integer))
            or isinstance(self.action_repeat, bool)
            or self.action_repeat < 1
        ):
            bad("action_repeat", "must be an integer >= 1")
        if isinstance(self.sensor, tuple):  # one entry per UAV (__post_init__ made it a tuple of names)
            if len(self.sensor) != self.n_uavs:
                bad("sensor", f"has {len(self.sensor)} entries for {self.n_uavs} UAVs: give one per UAV")
            for k, name in enumerate(self.sensor):
                if name not in SENSOR_TABLE:
                    bad("sensor", f"entry {k} ({name!r}) must be one of {SENSOR_TABLE.names}")
            if self.sensor_params:
                bad(
                    "sensor_params",
                    "must be empty with a sensor per UAV: each UAV's entry flies its declared defaults "
                    "(parameters by UAV are not supported)",
                )
        for table in (TRUTH_TABLE, FILTER_TABLE, REWARD_TABLE, SENSOR_TABLE):
            if table is SENSOR_TABLE and isinstance(self.sensor, tuple):
                continue  # checked by entry above
            if getattr(self, table.field) not in table:
                bad(table.field, f"must be one of {table.names}")
        # a sensor whose scans the filter cannot read (a layout it has no residual for): refused here, before
        # a World, a pool of workers or a leaderboard starts on it
        for name in dict.fromkeys(self.sensors):
            why = filter_refusal(name)
            if why is not None:
                bad("sensor", f"{name!r} {why}" if isinstance(self.sensor, tuple) else why)
        for table in PARAM_TABLES:
            if table is SENSOR_TABLE and isinstance(self.sensor, tuple):
                continue  # each entry's defaults (sensor_params is empty, checked above)
            entry, pfield = table[getattr(self, table.field)], PARAM_FIELDS[table.field]
            try:
                entry.param_values(getattr(self, pfield), table.field)
            except ValueError as e:
                raise ValueError(f"scenario {self.name!r}: {pfield}: {e}") from None
        if not math.isfinite(self.reward_scale):
            bad("reward_scale", "must be finite")
        starts = self.starts
        if starts.shape != (self.n_uavs, 2) or not np.isfinite(starts).all():
            bad("uav_starts", f"must be {self.n_uavs} finite (x, y) pairs")
        # vector fields carry bounds like the scalars: beyond them every step is inf or NaN
        if np.abs(starts).max() > MAX_POSITION:
            bad("uav_starts", f"must lie within {MAX_POSITION:g} m of the origin")
        if len(self.target_xy0) != 2 or not np.isfinite(self.target_xy0).all():
            bad("target_xy0", "must be a finite (x, y) pair")
        if np.abs(self.target_xy0).max() > MAX_POSITION:
            bad("target_xy0", f"must lie within {MAX_POSITION:g} m of the origin")
        if self.target_v0 is not None and (len(self.target_v0) != 2 or not np.isfinite(self.target_v0).all()):
            bad("target_v0", "must be a finite (vx, vy) pair or None")
        if self.target_v0 is not None and np.abs(self.target_v0).max() > _BOUNDS["target_speed"][1]:
            bad("target_v0", f"components must be at most {_BOUNDS['target_speed'][1]:g} m/s, as target_speed")
        for row in self.maneuver_schedule:
            if len(row) != 4 or not np.isfinite(row).all() or row[1] < row[0]:
                bad("maneuver_schedule", "rows must be finite (t0, t1, ax, ay) with t1 >= t0")
            if max(abs(row[2]), abs(row[3])) > MAX_ACCELERATION:
                bad("maneuver_schedule", f"accelerations must be at most {MAX_ACCELERATION:g} m/s² per axis")
        if not math.isfinite(self.uav_heading0):
            bad("uav_heading0", "must be finite")
        for name in ("track_init_index", "track_iterate_index"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating, np.integer)) and v > 0 and not math.isnan(v)):
                bad(name, "must be a positive number (inf switches the step off)")
        for name in ("track_iterations", "track_gate_coast", "track_reinit_gated", "track_nis_window"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                bad(name, "must be an integer >= 1")
        if not (isinstance(self.track_gate, (int, float, np.floating, np.integer)) and 0.0 < self.track_gate <= 1.0):
            bad("track_gate", "must lie in (0, 1] (1 = no gate)")
        if not (isinstance(self.track_nis_level, (float, np.floating)) and 0.5 <= self.track_nis_level < 1.0):
            bad("track_nis_level", "must lie in [0.5, 1)")
        mp = self.max_partners
        if mp is not None and (
            not isinstance(mp, (int, np.integer)) or isinstance(mp, bool) or not self.n_uavs - 1 <= mp < MAX_UAVS
        ):
            bad("max_partners", f"must be None or an integer in [n_uavs - 1 = {self.n_uavs - 1}, {MAX_UAVS - 1}]")


#: Per Scenario field: (unit, what it is). ``python -m uavtrack_env.settings`` lists them with
#: each preset's default and the bounds ``Scenario.validate`` enforces; a test keeps this table
#: and the dataclass in step (a new field without an entry fails it).
FIELD_DOCS: dict[str, tuple[str, str]] = {
    "name": ("", "label of the scenario (presets: paper-N, maneuver-N, random-N)"),
    "n_uavs": ("", "UAVs in the team"),
    "dt": ("s", "simulation step"),
    "horizon": ("s", "episode length (a whole number of steps)"),
    "uav_starts": ("m", "((x, y), ...) UAV start positions; None: a line through the origin across the line of sight"),
    "uav_heading0": ("rad", "initial heading of every UAV (0 = +x, counter-clockwise)"),
    "v_cruise": ("m/s", "speed at reset and the reference of the arrival rule's closing speed"),
    "v_min": ("m/s", "lowest commanded speed"),
    "v_max": ("m/s", "highest commanded speed"),
    "omega_max": ("rad/s", "largest turn rate"),
    "start_jitter_xy": ("m", "std of each UAV's start position (0: the deterministic starts)"),
    "start_jitter_heading": ("rad", "std of each UAV's start heading"),
    "target_jitter_xy": ("m", "std of the target's start position"),
    "target_truth": ("", "true target motion: an entry of the truth table (see below)"),
    "target_xy0": ("m", "(x, y) target start"),
    "target_speed": ("m/s", "target speed (with target_heading; ignored when target_v0 is given)"),
    "target_heading": ("rad", "target heading"),
    "target_v0": ("m/s", "(vx, vy) target velocity; overrides speed and heading"),
    "q_cv": ("m²/s³", "CV models' white-acceleration spectral density (the filter's and a cv truth's)"),
    "filter_model": ("", "the filter's motion model: an entry of the filter table (see below)"),
    "singer_alpha": ("1/s", "Singer model's manoeuvre rate (inverse time constant)"),
    "singer_sigma2": ("m²/s⁴", "Singer model's acceleration variance"),
    "maneuver_schedule": ("s, m/s²", "((t0, t1, ax, ay), ...) accelerations of the maneuver truth"),
    "truth_params": ("", "the true motion's own parameters, {name: value} (set one as --set target_truth.NAME=V)"),
    "sensor": ("", "the UAVs' sensor: an entry of the sensor table (see below), or one per UAV (--set sensor=a,b,c)"),
    "sensor_params": ("", "the sensor's own parameters, {name: value} (set one as --set sensor.NAME=V)"),
    "sigma_r": ("m", "range noise std"),
    "sigma_theta": ("rad", "bearing noise std (the paper's 0.1° is 0.001745 rad)"),
    "max_range": ("m", "detection range (inf: unlimited)"),
    "p_detect": ("", "probability that a scan in range detects the target"),
    "fov": ("rad", "sensor field of view, full angle about the heading (inf: all round)"),
    "comm_range": ("m", "longest link a message crosses (inf: unlimited)"),
    "p_link": ("", "probability that one directed message of one step is delivered"),
    "comm_delay": ("steps", "steps a delivered message takes"),
    "init_vel_std": ("m/s", "std of the first estimate's velocity"),
    "init_acc_std": ("m/s²", "std of the first estimate's acceleration (Singer filter)"),
    "cue_std": ("m", "std of the external cue a track starts from when no UAV detects at reset"),
    "min_fuse_range": ("m", "scans from closer than this to the estimate are not fused (zero-range guard)"),
    "track_init_index": ("", "nonlinearity index above which a scan re-initiates the track (inf: never)"),
    "track_iterate_index": ("", "nonlinearity index above which the update is gated and iterated (inf: never)"),
    "track_iterations": ("", "Gauss-Newton passes of the iterated update (1: the single update)"),
    "track_gate": ("", "chi-square(2) validation gate probability (1: no gate)"),
    "track_gate_coast": ("steps", "also gate from this many steps since the last fused scan"),
    "track_reinit_gated": ("steps", "restart the track after this many consecutive all-gated steps"),
    "track_nis_window": ("steps", "steps with scans in the windowed NIS consistency test"),
    "track_nis_level": ("", "the windowed NIS test's one-sided chi-square level"),
    "reward": ("", "the team reward: an entry of the reward table (see below)"),
    "reward_params": ("", "the reward's own parameters, {name: value} (set one as --set reward.NAME=V)"),
    "reward_scale": ("", "factor on the reward"),
    "min_separation": ("m", "UAV pairs closer than this are penalised (0: off)"),
    "separation_penalty": ("", "reward taken per UAV pair and step closer than min_separation"),
    "keepout_radius": ("m", "UAVs closer than this to the true target are penalised (0: off)"),
    "keepout_penalty": ("", "reward taken per UAV and step inside keepout_radius"),
    "standoff": ("m", "rule: no UAV closer to the true target (0: no rule; tasks set it)"),
    "arrival_radius": ("m", "rule: the closing corridor's final radius (0: no rule; tasks set it)"),
    "arrival_slack": ("", "the corridor starts at (1 + slack) times each UAV's start range"),
    "arrival_grace": ("s", "the corridor starts closing after this time"),
    "arrival_closing": ("", "the corridor closes at this fraction of v_cruise"),
    "arrival_penalty": ("1/km", "reward taken per UAV, step and km outside the arrival corridor (0: off)"),
    "action_repeat": ("steps", "simulation steps per decision"),
    "max_partners": ("", "padded partner slots of the observation (None: N - 1, no padding)"),
    "extra": ("", "free-form notes, never read by the simulator"),
}


def numeric_bounds(name: str) -> tuple[float, float] | None:
    """``(lo, hi)`` that ``Scenario.validate`` holds field ``name`` inside, or None if it has none."""
    return _BOUNDS.get(name)


def field_bounds(name: str) -> str:
    """The values ``Scenario.validate`` accepts for field ``name``, in words (for listings)."""
    if name in _BOUNDS:
        lo, hi = _BOUNDS[name]
        text = f"[{lo:g}, {hi:g}]"
    elif name == "n_uavs":
        text = f"integer in [1, {MAX_UAVS}]"
    elif name == "p_detect":
        text = "(0, 1]"
    elif name == "track_gate":
        text = "(0, 1]"
    elif name == "track_nis_level":
        text = "[0.5, 1)"
    elif name in ("track_init_index", "track_iterate_index"):
        text = "> 0 or inf"
    elif name in ("track_iterations", "track_gate_coast", "track_reinit_gated", "action_repeat"):
        text = "integer >= 1"
    elif name == "track_nis_window":
        text = f"integer in [1, {MAX_NIS_WINDOW}]"
    elif name == "max_partners":
        text = f"None or integer in [n_uavs - 1, {MAX_UAVS - 1}]"
    elif name in ("uav_starts", "target_xy0"):
        text = f"|x|, |y| <= {MAX_POSITION:g}"
    elif name == "target_v0":
        text = f"None or |v| <= {_BOUNDS['target_speed'][1]:g} per axis"
    elif name == "maneuver_schedule":
        text = f"rows with t1 >= t0, |a| <= {MAX_ACCELERATION:g} per axis"
    elif name in ("target_truth", "filter_model", "reward", "sensor"):
        table = {
            "target_truth": TRUTH_TABLE,
            "filter_model": FILTER_TABLE,
            "reward": REWARD_TABLE,
            "sensor": SENSOR_TABLE,
        }[name]
        text = "one of " + ", ".join(table.names)
        if name == "sensor":  # an entry whose scans the filter cannot read is listed, and refused, apart
            flown = [s for s in table.names if filter_refusal(s) is None]
            text = "one of " + ", ".join(flown)
            if len(flown) < len(table.names):
                others = ", ".join(s for s in table.names if s not in flown)
                text += f" ({others}: FIM, geometry, RHO-pair and PCRLB helpers only)"
    elif name in PARAM_FIELDS.values():
        text = "the entry's parameters (listed below)"
    elif name in ("max_range", "fov"):
        text = "> 0 or inf"
    elif name == "comm_range":
        text = ">= 0 or inf"
    elif name == "p_link":
        text = "[0, 1]"
    elif name == "comm_delay":
        text = f"integer in [0, {MAX_COMM_DELAY}]"
    elif name in ("uav_heading0", "target_heading"):
        text = "finite"
    elif name in ("start_jitter_heading", "standoff"):
        text = ">= 0, finite"
    else:
        text = "any"
    if name == "horizon":
        text += f", at most {MAX_STEPS} steps of dt"
    return text


def _paper(n: int, **kw) -> Scenario:
    return Scenario(name=f"paper-{n}uav", n_uavs=n, **kw)


def _maneuver(n: int) -> Scenario:
    return Scenario(
        name=f"maneuver-{n}uav", n_uavs=n, target_truth="maneuver", filter_model="singer", target_v0=(20.0, 0.0)
    )


def _random(n: int) -> Scenario:
    return Scenario(
        name=f"random-{n}uav",
        n_uavs=n,
        start_jitter_xy=2_000.0,
        start_jitter_heading=30 * DEG,
        target_jitter_xy=15_000.0,
    )


#: The variant tables whose entries declare parameters, and the Scenario field holding the values
#: by table field (``reward`` -> ``reward_params``; the override ``reward.weight`` sets one)
PARAM_FIELDS = {"target_truth": "truth_params", "reward": "reward_params", "sensor": "sensor_params"}
PARAM_TABLES = (TRUTH_TABLE, REWARD_TABLE, SENSOR_TABLE)


_PRESETS = {
    **{f"paper-{n}uav": (lambda n=n: _paper(n)) for n in (2, 3, 4)},
    **{f"maneuver-{n}uav": (lambda n=n: _maneuver(n)) for n in (2, 3, 4)},
    **{f"random-{n}uav": (lambda n=n: _random(n)) for n in (2, 3, 4)},
}


def names() -> list[str]:
    """Names of the preset scenarios."""
    return list(_PRESETS)


def check_overrides(keys) -> None:
    """Raise ``ValueError`` for override keys that are not Scenario fields (or ``<field>.<param>``
    keys of a variant table: ``reward.weight``), with close matches."""
    valid = [f.name for f in fields(Scenario)]
    for k in keys:
        if isinstance(k, str) and "." in k:
            prefix, _, param = k.partition(".")
            if prefix not in PARAM_FIELDS:
                raise ValueError(
                    f"override {k!r}: a dotted key sets an entry's parameter and starts with one of "
                    f"{', '.join(PARAM_FIELDS)} (e.g. reward.weight=2)"
                )
            if not param.isidentifier():
                raise ValueError(f"override {k!r}: {param!r} is not a parameter name")
            continue
        if k == "name":
            raise ValueError("'name' is the preset's own name, not an override (pick the scenario by name instead)")
        if k not in valid:
            close = difflib.get_close_matches(k, valid, n=3, cutoff=0.5)
            hint = f"; did you mean {', '.join(close)}?" if close else f"; valid fields: {', '.join(valid)}"
            raise ValueError(f"unknown scenario field {k!r}{hint}")


def parse_overrides(items) -> dict:
    """``["key=value", ...]`` (values parsed as JSON where they parse) -> validated overrides."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ValueError(f"scenario overrides are key=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    check_overrides(out)
    return out


def with_max_cycles(sc: Scenario, max_cycles: int | None, horizon_given: bool = False) -> Scenario:
    """``sc`` with PettingZoo's ``max_cycles`` (decisions per episode) as its horizon.

    ``max_cycles=None`` returns ``sc``. Giving both ``max_cycles`` and a ``horizon`` override
    is ambiguous and raises.
    """
    if max_cycles is None:
        return sc
    if not isinstance(max_cycles, (int, np.integer)) or isinstance(max_cycles, bool) or max_cycles < 1:
        raise ValueError(f"max_cycles must be a positive integer (decisions per episode), got {max_cycles!r}")
    if horizon_given:
        raise ValueError("give either max_cycles or a horizon override, not both")
    return replace(sc, horizon=int(max_cycles) * sc.action_repeat * sc.dt)


def get(name: str | Scenario = "paper-2uav", **overrides) -> Scenario:
    """A fresh copy of preset ``name`` (or of a Scenario) with validated keyword overrides."""
    if isinstance(name, Scenario):
        base = name
    elif name in _PRESETS:
        base = _PRESETS[name]()
    else:
        close = difflib.get_close_matches(str(name), names(), n=3, cutoff=0.4)
        hint = f"; did you mean {', '.join(close)}?" if close else ""
        raise ValueError(f"unknown scenario {name!r}{hint} (presets: {', '.join(names())})")
    check_overrides(overrides)
    return replace(base, **entry_param_overrides(base, overrides))


def entry_param_overrides(base: Scenario, overrides: dict) -> dict:
    """``overrides`` with its dotted ``<field>.<param>`` keys (``reward.weight=2``) folded into the
    params fields (``reward_params``). They go over a ``reward_params`` given as a whole, else
    over ``base``'s values where the entry stays the same; an override that changes the entry
    (``reward=...``) drops ``base``'s values, which belong to the old entry."""
    out = {k: v for k, v in overrides.items() if "." not in k}
    for table_field, pfield in PARAM_FIELDS.items():
        if table_field in out and out[table_field] != getattr(base, table_field) and pfield not in out:
            out[pfield] = {}
        dotted = {
            k.partition(".")[2]: v for k, v in overrides.items() if "." in k and k.partition(".")[0] == table_field
        }
        if not dotted:
            continue
        start = out.get(pfield, getattr(base, pfield))
        if not isinstance(start, Mapping):
            raise ValueError(f"{pfield}={start!r} must be a dict of parameter names to numbers")
        out[pfield] = {**start, **dotted}
    return out
