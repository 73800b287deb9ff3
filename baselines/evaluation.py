"""Monte Carlo episodes of one policy on one scenario, as a pure function.

``run_episodes(policy, scenario, seeds)`` steps all the seeds' episodes in *one* batched
World (B = len(seeds)), so a scripted policy decides for every episode at once. Its
result depends only on its arguments, which is what lets the serial, process and Ray
backends return identical records for the same seeds.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np

from uavtrack_env import rules, scenarios
from uavtrack_env.models.fim import bearing_separations
from uavtrack_env.models.targets import truth_in_model_order
from uavtrack_env.observations import observe
from uavtrack_env.world import World

from . import metrics

SERIES = (
    "pos_sq",
    "vel_sq",
    "entropy",
    "nees",
    "form_err",
    "crlb_pos",
    "crlb_opt",
    "min_range",
    "min_sep",
    "max_range",
    "corridor_excess",
)
#: Track status per step (TeamPicture's fields of the same names; the three counters are cumulative over the episode)
TRACK_SERIES = ("track_consistent", "steps_since_detection", "gated_scans", "track_reinits", "iterated_updates")
#: their ``filters.TRACK_STATUS`` fields (after ``track_consistent``, read from ``inconsistent``)
_TRACK_COLS = ("since", "gated", "reinit", "iterated")
#: The series only a networked scenario's run holds (``Scenario.networked``; see :class:`_Recorder`):
#: ``uav_pos_sq`` and ``uav_nees`` ``(M, T, N)`` per UAV from its own filter, the fused filter's
#: ``fused_pos_sq`` and ``fused_nees``, ``disagreement_sq`` (``metrics.disagreement_sq``) and
#: ``messages_delivered`` (cumulative over the episode), each ``(M, T)``
NETWORK_SERIES = ("uav_pos_sq", "uav_nees", "fused_pos_sq", "fused_nees", "disagreement_sq", "messages_delivered")


@dataclass
class EpisodeSpec:
    """What to run: a policy name with parameters and a scenario name with overrides."""

    policy: str
    scenario: str
    policy_params: dict = field(default_factory=dict)
    overrides: dict = field(default_factory=dict)

    def build_scenario(self):
        """The Scenario object."""
        return scenarios.get(self.scenario, **self.overrides)


#: Steps recorded between two reductions of the recorded states to the series: bounds the
#: memory of the state copies (about 0.3 kB per env and step) whatever the episode length
RECORD_BLOCK = 256


def run_episodes(spec: EpisodeSpec, seeds, record_tracks: bool = True) -> dict:
    """Run one episode per seed; returns per-step series ``(M, T)`` and per-episode records.

    Returns a dict with ``series`` (``SERIES`` plus ``reward``, each ``(M, T)``, and on a
    networked scenario :data:`NETWORK_SERIES`; see :class:`_Recorder` for what the estimate's
    series mean there), ``seeds``,
    ``latency_us`` (median per team decision), ``wall_s`` and, if ``record_tracks``, the
    first episode's ``tracks`` (UAV positions ``(T+1, N, 2)``, true and estimated target).
    """
    from . import make_policy

    seeds = [int(s) for s in seeds]
    sc = spec.build_scenario()
    world = World(sc, num_envs=len(seeds))
    world.reset(seeds=seeds)
    policy = make_policy(spec.policy, world, **spec.policy_params)
    policy.reset(seed=seeds[0])
    recorder = _Recorder(world, record_tracks)
    t0 = time.perf_counter()
    while not world.truncated.all():
        obs = observe(world) if policy.uses_observations else None
        world.act(policy.act_batch(world.team(), obs), on_substep=recorder.record)
    recorder.flush()
    wall = time.perf_counter() - t0
    result = {
        "series": recorder.series,
        "seeds": seeds,
        "latency_us": policy.median_latency_us(),
        "wall_s": wall,
        "n_state": world.motion_model.dim,
        "dt": sc.dt,
        "standoff": float(sc.standoff),
        "arrival_radius": float(sc.arrival_radius),
    }
    if record_tracks:
        result["tracks"] = recorder.tracks()
    return result


class _Recorder:
    """The per-step series of :func:`run_episodes`, from copies of the World's state.

    Each step only copies the state arrays (a few µs); every :data:`RECORD_BLOCK` steps, and at
    the end, the copies are reduced to the series with one vectorised call per metric over
    all the block's steps and envs at once, and the two bounds advance in one compiled loop
    (``metrics.PCRLB.advance``). Every metric is a per-env, per-step function of the state, so
    the numbers equal a step-by-step evaluation bit for bit.

    **On a network** (``World.network`` set) no UAV holds the fused estimate, so the estimate's
    series (``pos_sq``, ``vel_sq``, ``entropy``, ``nees``) are the mean over the UAVs of each
    UAV's own filter (``NetworkState`` current filter ``[:, i, 0]``): what the agents know, and
    what the task headline (read from ``pos_sq``) ranks. The fused filter's error and NEES,
    computed from every scan whether delivered or not, stay beside them as ``fused_pos_sq`` and
    ``fused_nees`` with the other :data:`NETWORK_SERIES`. On a perfect network every local filter
    is the fused one, the World keeps none, and the series are the fused filter's as before.
    The bounds (``crlb_pos``, ``crlb_opt``) and the track status stay the fused filter's: every
    scan of the flown trajectory, a lower bound on each local filter too.
    """

    def __init__(self, world: World, record_tracks: bool):
        w, sc = world, world.scenario
        self.world, self.sc = w, sc
        M, T, N, n = w.n_envs, sc.n_steps, w.n_uavs, w.motion_model.dim
        self.series = {k: np.empty((M, T)) for k in SERIES + TRACK_SERIES + ("reward",)}
        self.pcrlb, self.anchor = metrics.PCRLB(w), metrics.PCRLB(w)
        self.start_range = w.start_range.copy()
        S = min(RECORD_BLOCK, T)
        self.buf = {
            "x": np.empty((S, M, n)),
            "P": np.empty((S, M, n, n)),
            "truth": np.empty((S, M) + w.truth.shape[1:]),
            "uav": np.empty((S, M, N, 2)),
            "detected": np.empty((S, M, N), dtype=np.bool_),
            "reward": np.empty((S, M)),
            "status": np.empty((S, M) + w.track_status.shape[1:], dtype=w.track_status.dtype),
            "t": np.empty((S, M), dtype=w.t.dtype),
        }
        self.net = w.network
        if self.net is not None:
            self.series.update({k: np.empty((M, T, N)) for k in NETWORK_SERIES[:2]})
            self.series.update({k: np.empty((M, T)) for k in NETWORK_SERIES[2:]})
            self.buf["net_x"] = np.empty((S, M, N, n))
            self.buf["net_P"] = np.empty((S, M, N, n, n))
            self.buf["delivered"] = np.empty((S, M), dtype=self.net.delivered.dtype)
        self.fill, self.k0 = 0, 0
        self.record_tracks = record_tracks
        pi = list(w.motion_model.pos_idx)
        self._track_parts = []
        if record_tracks:
            # the start of the replay, before the first step
            self._track_parts.append(
                (w.uav_pos[:1].copy(), w.target_xy[:1].copy(), w.estimate_xy[:1].copy(), w.P[:1][:, pi][:, :, pi])
            )

    def record(self, w: World) -> None:
        """``on_substep`` of ``World.act``: copy the state after one step."""
        i, b = self.fill, self.buf
        if i == 0:
            self.k0 = int(w.t[0]) - 1
        b["x"][i] = w.x
        b["P"][i] = w.P
        b["truth"][i] = w.truth
        b["uav"][i] = w.uav_pos
        b["detected"][i] = w.detected
        b["reward"][i] = w.last_reward
        b["status"][i] = w.track_status
        b["t"][i] = w.t
        if self.net is not None:
            b["net_x"][i] = self.net.x[:, :, 0]
            b["net_P"][i] = self.net.P[:, :, 0]
            b["delivered"][i] = self.net.delivered
        self.fill = i + 1
        if self.fill == len(b["x"]):
            self.flush()

    def flush(self) -> None:
        """Reduce the copied steps to their columns of the series."""
        S = self.fill
        if S == 0:
            return
        self.fill = 0
        w, sc, out = self.world, self.sc, self.series
        model = w.motion_model
        M = w.n_envs
        b = {k: v[:S] for k, v in self.buf.items()}
        flat = {k: v.reshape((S * M,) + v.shape[2:]) for k, v in b.items()}
        pi, vi = list(model.pos_idx), list(model.vel_idx)
        truth_m = truth_in_model_order(flat["truth"], model)
        target_xy = flat["truth"][:, ::3]
        uav = flat["uav"]
        err = flat["x"] - truth_m
        ks = slice(self.k0, self.k0 + S)

        def put(key, values):
            # (S M, ...) rows, step-major, into the series' (M, T, ...) columns of this block
            values = np.asarray(values)
            out[key][:, ks] = values.reshape((S, M) + values.shape[1:]).swapaxes(0, 1)

        if self.net is None:
            put("pos_sq", (err[:, pi] ** 2).sum(axis=1))
            put("vel_sq", (err[:, vi] ** 2).sum(axis=1))
            put("entropy", metrics.entropy(flat["P"]))
            put("nees", metrics.nees(err, flat["P"]))
        else:
            self._put_network(put, flat, err, truth_m, pi, vi)
        put("form_err", metrics.formation_error(bearing_separations(uav, target_xy)))
        truth_steps = truth_m.reshape(S, M, -1)
        out["crlb_pos"][:, ks] = self.pcrlb.advance(truth_steps, b["uav"], b["detected"]).T
        anchor_pos = metrics.optimal_geometry_positions(uav, target_xy).reshape(b["uav"].shape)
        out["crlb_opt"][:, ks] = self.anchor.advance(truth_steps, anchor_pos, b["detected"]).T
        out["reward"][:, ks] = b["reward"].T
        # the rules are scored from the truth, never from the estimate a policy sees
        rng = rules.ranges(uav, target_xy)
        put("min_range", rng.min(axis=1))
        put("max_range", rng.max(axis=1))
        put("min_sep", metrics.min_separation(uav))
        start = np.tile(self.start_range, (S, 1))
        put("corridor_excess", (rng - rules.corridor(start, flat["t"][:, None] * sc.dt, sc)).max(axis=1))
        status = flat["status"]
        put("track_consistent", status["inconsistent"] == 0)
        for key, col in zip(TRACK_SERIES[1:], _TRACK_COLS):
            put(key, status[col])
        if self.record_tracks:
            P0 = b["P"][:, 0]
            self._track_parts.append(
                (b["uav"][:, 0].copy(), b["truth"][:, 0, ::3].copy(), b["x"][:, 0, :: model.order].copy(),
                 P0[:, pi][:, :, pi])
            )  # fmt: skip

    @staticmethod
    def _put_network(put, flat: dict, err: np.ndarray, truth_m: np.ndarray, pi: list, vi: list) -> None:
        # the estimate's series from each UAV's own filter (the class docstring), the fused beside;
        # put: flush's writer of (S M, ...) rows into the block's columns
        own = flat["net_x"] - truth_m[:, None, :]  # (S M, N, n)
        own_P = flat["net_P"]
        uav_sq, uav_nees = (own[..., pi] ** 2).sum(axis=-1), metrics.nees(own, own_P)
        put("uav_pos_sq", uav_sq)
        put("uav_nees", uav_nees)
        put("pos_sq", uav_sq.mean(axis=-1))
        put("vel_sq", (own[..., vi] ** 2).sum(axis=-1).mean(axis=-1))
        put("entropy", metrics.entropy(own_P).mean(axis=-1))
        put("nees", uav_nees.mean(axis=-1))
        put("fused_pos_sq", (err[:, pi] ** 2).sum(axis=1))
        put("fused_nees", metrics.nees(err, flat["P"]))
        put("disagreement_sq", metrics.disagreement_sq(flat["net_x"][..., pi]))
        put("messages_delivered", flat["delivered"])

    def tracks(self) -> dict:
        """The first episode's replay: UAV positions ``(T+1, N, 2)``, true and estimated target
        ``(T+1, 2)`` and the estimate's position covariance ``(T+1, 2, 2)``."""
        parts = list(zip(*self._track_parts))
        return {k: np.concatenate(p) for k, p in zip(("uav", "truth", "estimate", "cov"), parts)}


def summarise_episodes(spec: EpisodeSpec, seeds) -> dict:
    """:func:`run_episodes` (no tracks) reduced to ``metrics.summarise``'s scalars plus
    ``violation_rate`` (the share of episodes breaking a rule of the scenario): the held-out
    evaluation the trainers log, select by and draw their scripted levels with."""
    res = run_episodes(spec, seeds, record_tracks=False)
    recs = episode_records(res)
    return {
        **metrics.summarise(res["series"], res["dt"], res["n_state"]),
        "violation_rate": float(np.mean([r["violation"] for r in recs])),
    }


def episode_records(result: dict, window: tuple = (0.0, None)) -> list[dict]:
    """Per-episode scalar records (one dict per seed) for the JSON output; ``window`` is the
    headline's (its end places ``far_range_window_m``). A networked run's records also carry
    ``metrics.network_record``'s scalars (per-UAV and fused error and NEES, disagreement,
    messages delivered); every other run's are unchanged."""
    s = result["series"]
    ttf = metrics.time_to_formation(s["form_err"], result["dt"])
    return [
        {
            "seed": seed,
            "pos_rms": float(np.sqrt(s["pos_sq"][m].mean())),
            "vel_rms": float(np.sqrt(s["vel_sq"][m].mean())),
            "entropy_mean": float(s["entropy"][m].mean()),
            "nees_mean": float(s["nees"][m].mean()),
            "formation_time": None if np.isnan(ttf[m]) else float(ttf[m]),
            "return": float(s["reward"][m].sum()),
            **_bound_record(s, m, result["dt"], window),
            **metrics.rule_record(
                s["min_range"][m],
                s["min_sep"][m],
                dt=result["dt"],
                standoff=result.get("standoff", 0.0),
                max_range=s["max_range"][m] if "max_range" in s else None,
                corridor_excess=s["corridor_excess"][m] if "corridor_excess" in s else None,
                arrival_radius=result.get("arrival_radius", 0.0),
                window_end=window[1],
            ),
            **_track_record(s, m),
            **_network_record(s, m),
        }
        for m, seed in enumerate(result["seeds"])
    ]


def _network_record(s: dict, m: int) -> dict:
    """Episode ``m``'s network scalars (``metrics.network_record``); none off a network, so a
    perfect network's records are exactly what they were."""
    if "uav_pos_sq" not in s:
        return {}
    return metrics.network_record(
        s["uav_pos_sq"][m], s["uav_nees"][m], s["fused_pos_sq"][m], s["fused_nees"][m], s["disagreement_sq"][m],
        s["messages_delivered"][m], s["uav_pos_sq"].shape[2],
    )  # fmt: skip


def _bound_record(s: dict, m: int, dt: float, window: tuple) -> dict:
    """Episode ``m``'s bounds as RMS over ``window``: the PCRLB of its flown trajectory and the
    optimal-geometry anchor at its ranges (``metrics.optimal_geometry_positions``)."""
    out = {"pcrlb_rms": float(metrics.episode_rms(s["crlb_pos"][m : m + 1], dt, window)[0])}
    if "crlb_opt" in s:
        out["geometry_bound_rms"] = float(metrics.episode_rms(s["crlb_opt"][m : m + 1], dt, window)[0])
    return out


def _track_record(s: dict, m: int) -> dict:
    """Episode ``m``'s track status (docs/model.md §6.6): final counters, longest coast, time flagged."""
    if "track_reinits" not in s:  # a result from before the track status existed
        return {}
    return {
        **{k: int(s[k][m, -1]) for k in TRACK_SERIES[2:]},
        "max_steps_since_detection": int(s["steps_since_detection"][m].max()),
        "inconsistent_frac": float(1.0 - s["track_consistent"][m].mean()),
    }


@dataclass(frozen=True, eq=False)
class Evaluation(Mapping):
    """A leaderboard run: the merged results of each table, the run's wall time, and whether it finished.

    ``results[key][label]`` is the :func:`merge` of policy ``label``'s chunks on table ``key``
    (a task or a bare scenario). The object reads as that mapping too (``ev[key]``,
    ``ev.items()``, ``key in ev``), as the plain dict it replaces did; the wall time is a field,
    never one of the keys.
    """

    #: ``{key: {label: merged result}}``
    results: dict[str, dict[str, dict]]
    #: wall time of the whole run [s]
    wall_s: float
    #: True when Ctrl-C or a dead worker stopped the run: some policies hold fewer seeds than asked
    partial: bool = False
    #: what stopped a partial run: "Ctrl-C" or the lost worker's message ("" when it finished)
    why: str = ""

    def __getitem__(self, key: str) -> dict[str, dict]:
        return self.results[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.results)

    def __len__(self) -> int:
        return len(self.results)


def merge(results: list[dict]) -> dict:
    """Concatenate chunk results (in seed order) into one."""
    first = results[0]
    merged = {
        "series": {k: np.concatenate([r["series"][k] for r in results]) for k in first["series"]},
        "seeds": [s for r in results for s in r["seeds"]],
        "latency_us": float(np.median([r["latency_us"] for r in results])),
        "wall_s": float(sum(r["wall_s"] for r in results)),
        "n_state": first["n_state"],
        "dt": first["dt"],
        "standoff": first.get("standoff", 0.0),
        "arrival_radius": first.get("arrival_radius", 0.0),
    }
    if "tracks" in first:
        merged["tracks"] = first["tracks"]
    return merged
