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
from uavtrack_env.models import filters
from uavtrack_env.models.fim import bearing_separations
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
_TRACK_COLS = (filters.ST_SINCE, filters.ST_GATED, filters.ST_REINIT, filters.ST_ITERATED)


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


def run_episodes(spec: EpisodeSpec, seeds, record_tracks: bool = True) -> dict:
    """Run one episode per seed; returns per-step series ``(M, T)`` and per-episode records.

    Returns a dict with ``series`` (``SERIES`` plus ``reward``, each ``(M, T)``), ``seeds``,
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
    pcrlb, anchor = metrics.PCRLB(world), metrics.PCRLB(world)
    start_range = world.start_range.copy()
    T, M = sc.n_steps, len(seeds)
    out = {k: np.empty((M, T)) for k in SERIES + TRACK_SERIES}
    reward = np.zeros((M, T))
    tracks = {
        "uav": [world.uav_pos[0].copy()],
        "truth": [world.target_xy[0].copy()],
        "estimate": [world.estimate_xy[0].copy()],
    }
    pi, vi = list(world.motion_model.pos_idx), list(world.motion_model.vel_idx)
    tracks["cov"] = [world.P[0][np.ix_(pi, pi)].copy()]  # position block, for the replay's 3-sigma ellipse

    def record(w):
        k = int(w.t[0]) - 1
        err = w.x - w.truth_state()
        out["pos_sq"][:, k] = (err[:, pi] ** 2).sum(axis=1)
        out["vel_sq"][:, k] = (err[:, vi] ** 2).sum(axis=1)
        out["entropy"][:, k] = metrics.entropy(w.P)
        out["nees"][:, k] = metrics.nees(err, w.P)
        out["form_err"][:, k] = metrics.formation_error(bearing_separations(w.uav_pos, w.target_xy))
        out["crlb_pos"][:, k] = pcrlb.step()
        out["crlb_opt"][:, k] = anchor.step(metrics.optimal_geometry_positions(w.uav_pos, w.target_xy))
        reward[:, k] = w.last_reward
        # the rules are scored from the truth, never from the estimate a policy sees
        rng = rules.ranges(w.uav_pos, w.target_xy)
        out["min_range"][:, k], out["max_range"][:, k] = rng.min(axis=1), rng.max(axis=1)
        out["min_sep"][:, k] = metrics.min_separation(w.uav_pos)
        out["corridor_excess"][:, k] = (rng - rules.corridor(start_range, w.t[:, None] * sc.dt, sc)).max(axis=1)
        out["track_consistent"][:, k] = w.track_status[:, filters.ST_INCONSISTENT] == 0
        for key, col in zip(TRACK_SERIES[1:], _TRACK_COLS):
            out[key][:, k] = w.track_status[:, col]
        if record_tracks:
            tracks["uav"].append(w.uav_pos[0].copy())
            tracks["truth"].append(w.target_xy[0].copy())
            tracks["estimate"].append(w.estimate_xy[0].copy())
            tracks["cov"].append(w.P[0][np.ix_(pi, pi)].copy())

    t0 = time.perf_counter()
    while not world.truncated.all():
        obs = observe(world) if policy.uses_observations else None
        world.act(policy.act_batch(world.team(), obs), on_substep=record)
    wall = time.perf_counter() - t0
    result = {
        "series": {**out, "reward": reward},
        "seeds": seeds,
        "latency_us": policy.median_latency_us(),
        "wall_s": wall,
        "n_state": world.motion_model.dim,
        "dt": sc.dt,
        "standoff": float(sc.standoff),
        "arrival_radius": float(sc.arrival_radius),
    }
    if record_tracks:
        result["tracks"] = {k: np.asarray(v) for k, v in tracks.items()}
    return result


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
    headline's (its end places ``far_range_window_m``)."""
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
                result["dt"],
                result.get("standoff", 0.0),
                s["max_range"][m] if "max_range" in s else None,
                s["corridor_excess"][m] if "corridor_excess" in s else None,
                result.get("arrival_radius", 0.0),
                window[1],
            ),
            **_track_record(s, m),
        }
        for m, seed in enumerate(result["seeds"])
    ]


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
