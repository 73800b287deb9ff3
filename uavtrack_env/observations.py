"""Egocentric observations and the global state, computed from a World for all envs at once.

Per-agent observation (float32, every entry in [-1, 1]; N UAVs, ``3 (N - 1) + 8`` entries):

| index            | entry                                   | scaling                                   |
|------------------|-----------------------------------------|-------------------------------------------|
| 0                | own speed                               | (v - v_min)/(v_max - v_min) * 2 - 1       |
| 1, 2             | sin, cos of heading relative to the LOS | beta = psi - theta (0: flying at target)  |
| 3                | estimated range to the target           | log10(r / 1 km) / 3, clipped              |
| 4, 5             | target velocity relative to the UAV     | radial, cross-LOS, / (2 v_max)            |
| 6                | position uncertainty of the estimate    | log10(sqrt(sqrt(det P_pos)) / 1 m) / 4    |
| 7                | time fraction                           | t / horizon, in [0, 1]                    |
| 8 + 3k, +1, +2   | k-th partner (UAV i+1+k mod N): sin, cos of the signed bearing separation phi_j - phi_i; range ratio log(r_j / r_i) / 5, clipped, ranges floored at 1 m |

``phi`` are bearings seen from the estimated target and ``r`` ranges to it; the LOS of
entries 1-2 and 4-5 points from the UAV to the estimate (``theta = phi + pi``). Entry 0
clips at the ends of [v_min, v_max] (0 when they are equal), entries 3-7 and the range
ratios clip to [-1, 1]; sines and cosines need no clip. The separation is signed (sin
and cos) so a shared policy can tell its partners apart by side. Partners are listed in
cyclic index order, so "partner 0" is always the same neighbour.

**Padded layout** (``max_partners = K``, a Scenario field; ``None``, the default, keeps the
table above): the length ``8 + 4 K`` no longer depends on N, so one network can fly any
team of up to ``K + 1`` UAVs:

| index            | entry                                                              |
|------------------|--------------------------------------------------------------------|
| 0 ... 7          | own features, as above                                             |
| 8 + 3k, +1, +2   | partner slot k < K: the k-th partner's block as above if k < N - 1, else 0, 0, 0 |
| 8 + 3K + k       | presence mask of slot k: 1 if k < N - 1 (a real partner), else 0   |

With ``K = N - 1`` the first ``8 + 3 (N - 1)`` entries are the default observation, bit for
bit (``pad_observations`` turns one into the other). Slots keep the cyclic order, but a
network meant for any N should not rely on it: ``training.extractor`` pools the slots
symmetrically and ignores absent ones.

**On a network** (``Scenario.networked``, docs/model.md §8): agent i's row is computed from its
own filter (estimate and position information) and the partner positions it last received,
by the same formulas; on a perfect network these are the fused ones, so nothing changes.

Global state for a centralised critic (``5 N + 5`` entries in [-1, 1]): per UAV its
position relative to the estimated target / 200 km (2), sin/cos heading (2), speed as
above (1); then the estimate's velocity / v_max (2), its position uncertainty as above,
the time fraction, and the number of UAVs detecting the target / N. (It is not padded:
its length still follows N, so a centralised critic is for one team size. On a network it is
still the fused picture and the true UAV states: a centralised critic is privileged by design.)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .models.fim import bearing_from_target_scalar
from .models.kinematics import clip_scalar, fraction_from_speed, fraction_from_speed_scalar
from .world import run_threaded

LN10 = np.log(10.0)


#: Entries of the own block, and of each partner block, in either layout.
OWN_DIM, PARTNER_DIM = 8, 3


def check_max_partners(n_uavs: int, max_partners) -> None:
    """Raise ``ValueError`` unless ``max_partners`` is None or an integer >= ``n_uavs - 1``."""
    if max_partners is None:
        return
    if not isinstance(max_partners, (int, np.integer)) or isinstance(max_partners, bool) or max_partners < 0:
        raise ValueError(f"max_partners={max_partners!r} must be None or an integer >= 0")
    if max_partners < n_uavs - 1:
        raise ValueError(
            f"max_partners={max_partners!r} is too small for {n_uavs} UAVs (each has {n_uavs - 1} partners)"
        )


def obs_dim(n_uavs: int, max_partners: int | None = None) -> int:
    """Length of one agent's observation (``8 + 4 max_partners`` in the padded layout)."""
    check_max_partners(n_uavs, max_partners)
    if max_partners is None:
        return OWN_DIM + PARTNER_DIM * (n_uavs - 1)
    return OWN_DIM + (PARTNER_DIM + 1) * int(max_partners)


def state_dim(n_uavs: int) -> int:
    """Length of the global state."""
    return 5 * n_uavs + 5


def _uncertainty_of(info_logdet):
    # log det P_pos / 4 = log of the geometric-mean position std [m]; the World keeps
    # -log det P_pos (the position information) up to date for the reward
    return -info_logdet / (4.0 * LN10) / 4.0


_uncertainty_scalar = njit(cache=True)(_uncertainty_of)  # the same formula inside the kernel


def _uncertainty(world) -> np.ndarray:
    return _uncertainty_of(world.info_logdet)


@njit(cache=True)
def _clip1(v):
    # the kinematics clip at the observation's bounds (a NaN passes through, as in global_state)
    return clip_scalar(v, -1.0, 1.0)


class ObservedArrays(NamedTuple):
    """The World arrays an observation reads (``World`` attributes of the same names, but
    ``uav_pos`` as ``uav``), as the compiled observer takes them (a plain tuple of this order)."""

    uav: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    x: np.ndarray
    info_logdet: np.ndarray
    t: np.ndarray


class ObserveOptions(NamedTuple):
    """What an observation of one scenario's World depends on, worked out once (:class:`Observer`):
    ``idx`` ``(4,)`` where x, y, vx, vy sit in the filter state; ``n_steps`` the horizon in steps;
    ``v_min``, ``v_max`` [m/s]; ``slots`` the partner slots (N - 1 unpadded); ``padded``: the
    layout pads to ``slots`` partners with a mask."""

    idx: np.ndarray
    n_steps: float
    v_min: float
    v_max: float
    slots: int
    padded: bool


@njit(cache=True, inline="always")
def _observe_env(b, rows, seen, opt, uavs, sep, out):
    # rows (i0, i1) of env b's observations out[b]; uavs (6, N): x, y, heading, speed of each UAV
    # as the observer holds them (the caller fills these), then r, phi (scratch); sep (2, N, N):
    # the pair separations' sin, cos (scratch); seen = (est, unc, tfrac): the estimate
    # (x, y, vx, vy), its uncertainty feature and the time fraction. Arrays are indexed whole,
    # never sliced or unpacked from a tuple: each of those makes a new reference that numba's
    # runtime counts with atomic instructions, and the counts were about a fifth of this loop's
    # time (perf, 4096 envs). The three array arguments are still counted once per call.
    i0, i1 = rows
    est, unc, tfrac = seen
    v_min, v_max, slots, padded = opt.v_min, opt.v_max, opt.slots, opt.padded
    ex, ey, evx, evy = est
    N = uavs.shape[1]
    mask0 = 8 + 3 * slots
    for i in range(N):
        dx, dy = uavs[0, i] - ex, uavs[1, i] - ey  # target -> UAV
        uavs[4, i] = np.hypot(dx, dy)
        uavs[5, i] = bearing_from_target_scalar(uavs[0, i], uavs[1, i], ex, ey)
    # sin, cos of the separation phi_j - phi_i, once per pair: phi_i - phi_j is exactly its
    # negative (IEEE subtraction), and libm's sin is odd and cos even to the bit (glibc reduces
    # |x| and sets the sign; tests/test_observations.py checks it on this machine's libm), so
    # the mirrored entries are the numbers a second call would give
    for i in range(N):
        for j in range(i + 1, N):
            d = uavs[5, j] - uavs[5, i]
            sd, cd = np.sin(d), np.cos(d)
            sep[0, i, j], sep[0, j, i] = sd, -sd
            sep[1, i, j] = sep[1, j, i] = cd
    for i in range(i0, i1):
        los = uavs[5, i] + np.pi
        beta = uavs[2, i] - los
        out[b, i, 0] = fraction_from_speed_scalar(uavs[3, i], v_min, v_max)
        out[b, i, 1] = np.sin(beta)
        out[b, i, 2] = np.cos(beta)
        out[b, i, 3] = _clip1(np.log10(max(uavs[4, i], 1.0) / 1000.0) / 3.0)
        vx = evx - uavs[3, i] * np.cos(uavs[2, i])
        vy = evy - uavs[3, i] * np.sin(uavs[2, i])
        c, s = np.cos(los), np.sin(los)
        out[b, i, 4] = _clip1((vx * c + vy * s) / (2.0 * v_max))
        out[b, i, 5] = _clip1((-vx * s + vy * c) / (2.0 * v_max))
        out[b, i, 6] = _clip1(unc)
        out[b, i, 7] = _clip1(tfrac)
        for k in range(1, N):
            j = (i + k) % N
            base = 8 + 3 * (k - 1)
            out[b, i, base] = sep[0, i, j]
            out[b, i, base + 1] = sep[1, i, j]
            out[b, i, base + 2] = _clip1(np.log(max(uavs[4, j], 1.0) / max(uavs[4, i], 1.0)) / 5.0)
        if padded:
            for k in range(slots):
                out[b, i, mask0 + k] = 1.0 if k < N - 1 else 0.0
            for q in range(8 + 3 * (N - 1), mask0):
                out[b, i, q] = 0.0


@njit(cache=True)
def _observe_batch(b0, b1, arrays, options, out):
    # envs b0 .. b1 - 1, one env and UAV at a time: a dozen scalars each, where numpy would make
    # ~40 temporaries. arrays, options: an ObservedArrays and an ObserveOptions as plain tuples
    # (numba types a plain tuple in C, a named one in Python at microseconds a call)
    a, opt = ObservedArrays(*arrays), ObserveOptions(*options)
    uav, heading, speed, x, info_logdet, t = a.uav, a.heading, a.speed, a.x, a.info_logdet, a.t
    idx, n_steps = opt.idx, opt.n_steps
    N = heading.shape[1]
    uavs, sep = np.empty((6, N)), np.empty((2, N, N))  # _observe_env's work
    for b in range(b0, b1):
        for i in range(N):
            uavs[0, i], uavs[1, i], uavs[2, i], uavs[3, i] = uav[b, i, 0], uav[b, i, 1], heading[b, i], speed[b, i]
        est = (x[b, idx[0]], x[b, idx[1]], x[b, idx[2]], x[b, idx[3]])
        unc = _uncertainty_scalar(info_logdet[b])
        _observe_env(b, (0, N), (est, unc, t[b] / n_steps), opt, uavs, sep, out)


@njit(cache=True)
def _observe_local(known, x, info_logdet, t, options, out):
    # every env's agents on a network, each from its own filter (x (B, N, n), info_logdet (B, N))
    # and the partner states it holds (known (B, N, N, 4)): one _observe_env per agent, its own row
    opt = ObserveOptions(*options)
    idx, n_steps = opt.idx, opt.n_steps
    N = x.shape[1]
    uavs, sep = np.empty((6, N)), np.empty((2, N, N))  # _observe_env's work
    for b in range(x.shape[0]):
        for i in range(N):
            for j in range(N):
                for q in range(4):
                    uavs[q, j] = known[b, i, j, q]
            est = (x[b, i, idx[0]], x[b, i, idx[1]], x[b, i, idx[2]], x[b, i, idx[3]])
            unc = _uncertainty_scalar(info_logdet[b, i])
            _observe_env(b, (i, i + 1), (est, unc, t[b] / n_steps), opt, uavs, sep, out)


@njit(cache=True, parallel=True)
def _observe_threads(n_chunks, arrays, options, out):
    # _observe_batch on n_chunks contiguous slices of the batch, one per thread: each env is
    # still observed alone by the same code, so the thread count changes no number
    B = out.shape[0]
    for k in prange(n_chunks):
        _observe_batch(k * B // n_chunks, (k + 1) * B // n_chunks, arrays, options, out)


class Observer:
    """:func:`observe` for one World, with what depends only on its scenario worked out once.

    The env faces observe every step; the per-call set-up (the layout's checks, the state
    indices, the scenario's constants) cost as much as the compiled loop for a lone env.
    ``observer(out=None)`` returns what ``observe(world, max_partners, out)`` would, reading the
    World's arrays at the call (an array replaced by assignment is still the one read). A World
    with ``threads > 1`` is observed in as many slices, on numba's thread pool, as it steps.
    """

    __slots__ = ("world", "shape", "_options", "_chunks")

    def __init__(self, world, max_partners: int | None = None):
        sc = world.scenario
        N = world.n_uavs
        if max_partners is None:
            max_partners = getattr(sc, "max_partners", None)
        #: the World observed
        self.world = world
        #: ``(B, N, obs_dim)``, the shape of what a call returns
        self.shape = (world.n_envs, N, obs_dim(N, max_partners))
        m = world.motion_model
        padded = max_partners is not None
        options = ObserveOptions(
            idx=np.array(m.pos_idx + m.vel_idx, dtype=np.int64),
            n_steps=float(sc.n_steps),
            v_min=float(sc.v_min),
            v_max=float(sc.v_max),
            slots=int(max_partners) if padded else N - 1,
            padded=padded,
        )
        self._options = tuple(options)  # as the kernel takes it
        self._chunks = min(getattr(world, "threads", 1), world.n_envs)

    def __call__(self, out: np.ndarray | None = None) -> np.ndarray:
        """``(B, N, obs_dim)`` float32 observations, into ``out`` if given (same shape and dtype)."""
        if out is None:
            out = np.empty(self.shape, dtype=np.float32)
        elif out.shape != self.shape or out.dtype != np.float32:
            raise ValueError(f"out must be a float32 array of shape {self.shape}, got {out.dtype} {out.shape}")
        w = self.world
        if w.network is not None:  # each agent from its own filter and the partner states it holds
            net = w.network
            _observe_local(net.known, net.x[:, :, 0], net.info_logdet, w.t, self._options, out)
            return out
        arrays = (w.uav_pos, w.uav_heading, w.uav_speed, w.x, w.info_logdet, w.t)  # an ObservedArrays
        if self._chunks > 1:
            run_threaded(_observe_threads, self._chunks, arrays, self._options, out)
        else:
            _observe_batch(0, self.shape[0], arrays, self._options, out)
        return out


def observe(world, max_partners: int | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """``(B, N, obs_dim)`` float32 observations of every agent in every env (tables above).

    ``max_partners``: the padded layout with that many partner slots; default: the
    scenario's ``max_partners`` (``None`` there: the unpadded layout). ``out``: an array of
    that shape and dtype to fill instead of a new one (the mixed-N env writes each World's
    rows straight into its batch). A face that observes one World every step keeps an
    :class:`Observer` instead.
    """
    return Observer(world, max_partners)(out)


def pad_observations(obs: np.ndarray, max_partners: int) -> np.ndarray:
    """Unpadded observations ``(..., N, 8 + 3 (N - 1))`` -> the padded layout with ``max_partners`` slots.

    The same numbers ``observe`` gives with ``max_partners`` (it is what lets a padded model
    read an env built without the option).
    """
    obs = np.asarray(obs)
    if obs.ndim < 2:
        raise ValueError(f"observations must be (..., N, obs_dim), got shape {obs.shape}")
    N, d = obs.shape[-2:]
    if d != obs_dim(N):
        raise ValueError(
            f"observations of shape {obs.shape} are not the unpadded layout for {N} UAVs "
            f"(expected last dimension {obs_dim(N)})"
        )
    check_max_partners(N, max_partners)
    K = int(max_partners)
    out = np.zeros(obs.shape[:-1] + (obs_dim(N, K),), dtype=np.float32)
    out[..., :d] = obs
    out[..., OWN_DIM + PARTNER_DIM * K : OWN_DIM + PARTNER_DIM * K + N - 1] = 1.0
    return out


def global_state(world) -> np.ndarray:
    """``(B, state_dim)`` float32 global state (whole team and fused estimate)."""
    sc = world.scenario
    B, N = world.n_envs, world.n_uavs
    # filled in place, column block by block, each by the same numpy call on the same
    # contiguous input as a concatenation of the blocks would use (so the same numbers): a
    # dozen small arrays fewer, which was most of the cost for a lone env
    out = np.empty((B, 5 * N + 5))
    per_uav = out[:, : 5 * N].reshape(B, N, 5)
    per_uav[..., :2] = (world.uav_pos - world.estimate_xy[:, None, :]) / 200_000.0
    per_uav[..., 2] = np.sin(world.uav_heading)
    per_uav[..., 3] = np.cos(world.uav_heading)
    per_uav[..., 4] = fraction_from_speed(world.uav_speed, sc.v_min, sc.v_max)
    vel = world.estimate_vel
    out[:, 5 * N] = vel[:, 0] / sc.v_max
    out[:, 5 * N + 1] = vel[:, 1] / sc.v_max
    out[:, 5 * N + 2] = _uncertainty(world)
    out[:, 5 * N + 3] = world.t / sc.n_steps
    out[:, 5 * N + 4] = world.detected.sum(axis=1) / N
    return np.clip(out, -1.0, 1.0, out=out).astype(np.float32)
