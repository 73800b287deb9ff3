"""A filter per UAV, fed by what the links deliver (docs/model.md §8.2-8.3).

Each UAV ``i`` keeps its own information filter. At every step it predicts and adds the
information of the scans it holds for that step: its own and those of the partners whose
message reached it (``models.links``). A message carries the scan itself (sensor position,
measurement, detection flag), which is everything the sender's information increment
``H_j^T R^-1 H_j`` and ``H_j^T R^-1 (nu_j + H_j x-)`` is made of, so the receiver forms the
increment at its own prior: each scan enters each filter at most once, and no estimate is ever
shared, so no filter counts a piece of information twice and no cross-correlation between the
UAVs' estimates needs to be guessed (covariance intersection would be needed only if estimates
were exchanged). With every message delivered at once, UAV ``i`` adds exactly the scans the
fused filter adds, in the same order and with the same code, so every local filter equals the
World's fused filter bit for bit (tests/test_network.py).

**Delays, by an exact re-run.** A message of step ``k`` arrives at step ``k + d`` (``d`` =
``comm_delay``). Each UAV keeps two filters: the *settled* one, which holds every scan of steps
``<= k - d`` it will ever get, and the *current* one, what it knows now. At step ``k`` the
settled filter advances one step with the scans of step ``k - d`` (its own and the partners'
that arrived); the current filter is then the settled one re-run over steps ``k - d + 1 .. k``
with the UAV's own scans, the only ones it holds for them. This is the centralised-equivalent
answer to out-of-sequence measurements (no approximation, no correlation to bound), at the cost
of ``d + 1`` filter steps per UAV and step; the World keeps the last ``d + 1`` steps of scans per
env (``comm_delay`` is bounded by ``scenarios.MAX_COMM_DELAY``). Track management
(``tracking.track_update_one``) runs in each filter with its own status, in the settled filter
and again in the re-run, so a late message can change a gate decision that was made without it.

Each UAV also keeps the last state it received from each partner and the step it was sent
(``known``, ``known_t``): the partner states its picture shows, with their age.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ..variants import borrow
from .information_filter import Estimate, LinearMotion, ScanModel, Scans, position_logdet_one, predict_one
from .links import deliver_one
from .tracking import TRACK_STATUS, TrackParams, TrackState, track_update_one


class NetworkState(NamedTuple):
    """The per-UAV filters and the message buffers of a World's envs (``World.network``), updated
    in place by the step (B envs, N UAVs, n filter states, W the NIS window, D = ``comm_delay + 1``
    steps of messages kept, dz the scan's size).

    ``x`` ``(B, N, 2, n)``, ``P``, ``Y`` ``(B, N, 2, n, n)``, ``status`` ``(B, N, 2)``
    ``tracking.TRACK_STATUS`` records and ``nis`` ``(B, N, 2, W, 2)``: UAV ``i``'s current
    filter at ``[:, i, 0]`` and its settled one at ``[:, i, 1]`` (module docstring; without a
    delay only the current one is used); ``info_logdet`` ``(B, N)``: log det of the current
    position information. The messages of the last D steps, at slot ``step % D``: ``ring_xy``
    ``(B, D, N, 2)`` sender positions, ``ring_hs`` ``(B, D, N, 2)`` heading and speed, ``ring_z``
    ``(B, D, N, dz)`` and ``ring_det`` ``(B, D, N)`` the scans, ``ring_link`` ``(B, D, N, N)``
    which were delivered (``[.., i, j]``: to ``i`` from ``j``). ``known`` ``(B, N, N, 4)``: the
    last ``[x, y, heading, speed]`` of UAV ``j`` UAV ``i`` received, sent at step ``known_t``
    ``(B, N, N)``; ``delivered`` ``(B,)``: messages delivered between distinct UAVs this episode.
    """

    x: np.ndarray
    P: np.ndarray
    Y: np.ndarray
    status: np.ndarray
    nis: np.ndarray
    info_logdet: np.ndarray
    ring_xy: np.ndarray
    ring_hs: np.ndarray
    ring_z: np.ndarray
    ring_det: np.ndarray
    ring_link: np.ndarray
    known: np.ndarray
    known_t: np.ndarray
    delivered: np.ndarray


def network_state(n_envs: int, n_uavs: int, *, n: int, dz: int, window: int, delay: int) -> NetworkState:
    """A zeroed :class:`NetworkState` (identity covariances), filled by ``World.reset``."""
    B, N, D = int(n_envs), int(n_uavs), int(delay) + 1
    eye = np.broadcast_to(np.eye(n), (B, N, 2, n, n))
    return NetworkState(
        x=np.zeros((B, N, 2, n)),
        P=eye.copy(),
        Y=eye.copy(),
        status=np.zeros((B, N, 2), dtype=TRACK_STATUS),
        nis=np.zeros((B, N, 2, window, 2)),
        info_logdet=np.zeros((B, N)),
        ring_xy=np.zeros((B, D, N, 2)),
        ring_hs=np.zeros((B, D, N, 2)),
        ring_z=np.zeros((B, D, N, dz)),
        ring_det=np.zeros((B, D, N), dtype=bool),
        ring_link=np.zeros((B, D, N, N), dtype=bool),
        known=np.zeros((B, N, N, 4)),
        known_t=np.zeros((B, N, N), dtype=np.int64),
        delivered=np.zeros(B, dtype=np.int64),
    )


@njit(cache=True)
def borrowed_network(net):
    """The :class:`NetworkState` ``net`` (a plain tuple of its fields) as a record of borrowed views
    (``variants.borrow``): passing it to the per-env update then counts no references. Valid while
    ``net`` is, so only inside the kernel call that holds it."""
    return NetworkState(
        borrow(net[0]), borrow(net[1]), borrow(net[2]), borrow(net[3]), borrow(net[4]), borrow(net[5]),
        borrow(net[6]), borrow(net[7]), borrow(net[8]), borrow(net[9]), borrow(net[10]), borrow(net[11]),
        borrow(net[12]), borrow(net[13]),
    )  # fmt: skip


class NetworkWork(NamedTuple):
    """Work arrays of :func:`network_update_one`, allocated once per kernel call: ``prior`` the
    prediction (an ``Estimate``), ``scratch`` the filter's ``FilterScratch``, ``use`` ``(N,)`` bool."""

    prior: Estimate
    scratch: tuple
    use: np.ndarray


@njit(cache=True)
def _copy_status(dst, src):
    # field by field: numba writes a record's fields, not a whole record
    dst.age, dst.since, dst.gated, dst.reinit = src.age, src.since, src.gated, src.reinit
    dst.gated_run, dst.iterated, dst.guarded = src.gated_run, src.iterated, src.guarded
    dst.head, dst.inconsistent = src.head, src.inconsistent


assert TRACK_STATUS.names == (
    "age", "since", "gated", "reinit", "gated_run", "iterated", "guarded", "head", "inconsistent",
)  # fmt: skip  # _copy_status copies exactly these


class NetworkStep(NamedTuple):
    """What every env's :func:`network_update_one` of one kernel call shares: ``dims`` the filter's
    size token, ``motion`` its ``LinearMotion``, ``sm`` the ``ScanModel``, ``tp`` the ``TrackParams``,
    the links' ``delay`` (steps), ``comm_range`` (m) and ``p_link``, ``net`` the
    :class:`NetworkState` and ``work`` a :class:`NetworkWork`."""

    dims: tuple
    motion: LinearMotion
    sm: ScanModel
    tp: TrackParams
    delay: int
    comm_range: float
    p_link: float
    net: NetworkState
    work: NetworkWork


@njit(cache=True, error_model="numpy", inline="always")
def _filter_step(ns, f, i, s, scans):
    # one predict + track-managed update of UAV i's filter s (0 current, 1 settled), in place;
    # f: the env's (x, P, Y, status, nis) rows, borrowed (no reference counts on their views)
    x, P, Y = f[0][i, s], f[1][i, s], f[2][i, s]
    work = ns.work
    prior = work.prior
    predict_one(ns.dims, Estimate(x, P, Y), ns.motion, prior, work.scratch)
    track_update_one(
        ns.dims, prior, scans, ns.sm, ns.tp, TrackState(f[3][i, s], f[4][i, s]), Estimate(x, P, Y), work.scratch
    )


@njit(cache=True, error_model="numpy")
def network_update_one(ns, b, step, lkey, scans, heading, speed):
    """Env ``b``'s step ``step`` (from 1) on the network: its messages (``scans`` this step's
    ``Scans``, ``heading``, ``speed`` ``(N,)`` the senders' states) enter the buffers, the links are
    drawn (``models.links``; ``lkey`` the env's ``links.link_key``), and every UAV's filters advance
    (module docstring; ``ns`` a :class:`NetworkStep`)."""
    net, delay, sm = ns.net, ns.delay, ns.sm
    N = heading.shape[0]
    D = net.ring_z.shape[1]
    slot = step % D
    # the env's rows borrowed once (variants.borrow): each view below would otherwise cost an
    # atomic reference count, and there are dozens per UAV and step; net outlives the call
    ring_xy, ring_z, ring_det = borrow(net.ring_xy[b]), borrow(net.ring_z[b]), borrow(net.ring_det[b])
    ring_link, ring_hs = borrow(net.ring_link[b]), borrow(net.ring_hs[b])
    known, known_t = borrow(net.known[b]), borrow(net.known_t[b])
    x_b, P_b, Y_b, nis_b = borrow(net.x[b]), borrow(net.P[b]), borrow(net.Y[b]), borrow(net.nis[b])
    st_b = borrow(net.status[b])
    f = (x_b, P_b, Y_b, st_b, nis_b)
    for j in range(N):
        ring_xy[slot, j, 0], ring_xy[slot, j, 1] = scans.uav[j, 0], scans.uav[j, 1]
        ring_hs[slot, j, 0], ring_hs[slot, j, 1] = heading[j], speed[j]
        ring_det[slot, j] = scans.use[j]
        for q in range(ring_z.shape[2]):
            ring_z[slot, j, q] = scans.z[j, q]
    net.delivered[b] += deliver_one(lkey, step, scans.uav, ns.comm_range, ns.p_link, ring_link[slot])
    k0 = step - delay  # the step whose messages arrive now
    s = 1 if delay > 0 else 0  # the settled filter (the current one when nothing is late)
    use = ns.work.use
    for i in range(N):
        if k0 >= 1:
            s0 = k0 % D
            for j in range(N):
                use[j] = ring_det[s0, j] and ring_link[s0, i, j]
            _filter_step(ns, f, i, s, Scans(ring_xy[s0], ring_z[s0], use))
            for j in range(N):
                if j != i and ring_link[s0, i, j]:
                    known[i, j, 0], known[i, j, 1] = ring_xy[s0, j, 0], ring_xy[s0, j, 1]
                    known[i, j, 2], known[i, j, 3] = ring_hs[s0, j, 0], ring_hs[s0, j, 1]
                    known_t[i, j] = k0
        if delay > 0:
            # the current filter: the settled one re-run over the steps whose partner scans are still
            # in flight, with the UAV's own scans only
            x_b[i, 0, :] = x_b[i, 1, :]
            P_b[i, 0, :, :] = P_b[i, 1, :, :]
            Y_b[i, 0, :, :] = Y_b[i, 1, :, :]
            nis_b[i, 0, :, :] = nis_b[i, 1, :, :]
            _copy_status(st_b[i, 0], st_b[i, 1])
            for k in range(max(k0 + 1, 1), step + 1):
                sk = k % D
                for j in range(N):
                    use[j] = j == i and ring_det[sk, j]
                _filter_step(ns, f, i, 0, Scans(ring_xy[sk], ring_z[sk], use))
        known[i, i, 0], known[i, i, 1] = scans.uav[i, 0], scans.uav[i, 1]
        known[i, i, 2], known[i, i, 3] = heading[i], speed[i]
        known_t[i, i] = step
        net.info_logdet[b, i] = -position_logdet_one(P_b[i, 0], sm.pi, sm.pj)


def reset_network(net: NetworkState, idx: np.ndarray, *, x, P, Y, status, info_logdet, uav_states, z, detected) -> None:
    """Start the envs ``idx`` of ``net``: every UAV's filters at the team's first estimate and
    track status (``x``, ``P``, ``Y``, ``status``, ``info_logdet`` of the envs ``idx``, as the
    World's reset left them: the initiation from the first scans and the cue is shared before the
    episode, docs/model.md §8.2), an empty NIS window, the messages of step 0 (``uav_states``
    ``(M, N, 4)``, ``z``, ``detected``) in slot 0, every link of them delivered, and every
    partner's start state known, sent at step 0."""
    net.x[idx] = x[:, None, None]
    net.P[idx] = P[:, None, None]
    net.Y[idx] = Y[:, None, None]
    net.status[idx] = status[:, None, None]
    net.nis[idx] = 0.0
    net.info_logdet[idx] = info_logdet[:, None]
    for name in ("ring_xy", "ring_hs", "ring_z", "ring_det", "ring_link"):
        getattr(net, name)[idx] = 0
    net.ring_xy[idx, 0] = uav_states[..., :2]
    net.ring_hs[idx, 0] = uav_states[..., 2:]
    net.ring_z[idx, 0] = z
    net.ring_det[idx, 0] = detected
    net.ring_link[idx, 0] = True
    net.known[idx] = uav_states[:, None, :, :]
    net.known_t[idx] = 0
    net.delivered[idx] = 0
