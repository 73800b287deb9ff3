"""The batched simulator: B independent tracking problems stepped together.

One step, for every env at once (no Python loop over envs):

    kinematics -> target truth -> sensors -> EIF predict + fuse -> reward

A decision runs as one compiled kernel, ``_advance_envs``, that calls each model's own
per-env function (``kinematics.uav_step_one``, the scenario's ``targets.TRUTH_TABLE`` entry,
``sensors.measure_one``, ``information_filter.predict_one``, ``tracking.track_update_one``, ``rewards.reward_one``
with the scenario's ``rewards.REWARD_TABLE`` entry) for all ``action_repeat`` steps; the batched
numpy functions of those modules loop over the same per-env functions, so there is one
implementation of each model. The kernel takes four records, built here and nowhere else:
:class:`WorldState` (the arrays it updates, the one the World owns), :class:`StepConstants` (the
scenario's numbers), :class:`StepModels` (matrices and the variant tables' entry points and
parameters, packed into two arrays as :class:`PackedModels`) and ``tracking.TrackParams`` (the
track options). One call per decision is what makes a lone env and a small batch fast: the
per-call overhead of a dozen numpy calls per step, not the arithmetic, dominated there; what is
left of it is the unboxing of the call's arguments, hence the packing. A user's entry is called
through its address with its context record; the built-in defaults (the linear-Gaussian truth,
``range_bearing``, ``info_gain``) are called directly, so the compiler sees through their records:
the same functions, bit for bit, ~10 % faster an env-step at ``action_repeat`` 10 than through
the address. With ``threads > 1`` the batch is split into
slices run by ``_advance_threads`` on numba's thread pool; each env is still stepped alone
by the same code, so the numbers do not depend on the thread count. ``threads=None`` picks
the count from the batch size (:func:`auto_threads`).

The World knows nothing of PettingZoo or SB3; the ParallelEnv (B = 1) and the VecEnv
(B > 1) are two faces over it, and the scripted policies read its team picture.
Randomness is counter-based (``models.rng``): env ``b``'s numbers depend only on its own
seed and step, so env ``b`` of a batch replays exactly what a single env seeded alike does.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from . import rules
from .models import information_filter, kinematics, rng, sensors, tracking
from .models.decentralised import (
    NetworkStep,
    NetworkWork,
    borrowed_network,
    network_state,
    network_update_one,
    reset_network,
)
from .models.information_filter import FilterScratch, LinearMotion, ScanModel, filter_scratch, predict_one
from .models.kinematics import UavLimits, uav_step_one
from .models.links import link_key
from .models.sensors import (
    SENSOR_FUNCTIONS,
    SENSOR_TABLE,
    ScanContext,
    as_measure,
    sensor_entry,
    team_dim,
    team_sensor_params,
)
from .models.targets import (
    LINEAR_TRUTHS,
    TrueMotion,
    TruthContext,
    as_truth_step,
    filter_model,
    linear_gaussian_step,
    motion_params,
    truth_in_model_order,
)
from .models.tracking import Estimate, Scans, TrackParams, TrackState, track_update_one
from .rewards import REWARD_TABLE, RewardContext, info_logdet_one, position_information_logdet, reward_one
from .scenarios import Scenario
from .team import TeamPicture
from .variants import borrow

#: A field of view at or above this sees all round (the kernel skips the test)
TWO_PI = 2.0 * np.pi


class WorldState(NamedTuple):
    """The arrays a step updates in place, as the step kernel takes them (B envs, N UAVs, n
    filter states; a :class:`World` owns one, ``World.state``, and shows each field as its
    attribute of that name).

    ``uav_pos`` ``(B, N, 2)``, ``uav_heading``, ``uav_speed`` ``(B, N)``; ``truth`` ``(B, 6)``
    as ``[x, vx, ax, y, vy, ay]``; ``x`` ``(B, n)``, ``P`` and ``Y`` ``(B, n, n)``: the fused
    estimate, covariance and information; ``z`` ``(B, N, d)`` and ``detected`` ``(B, N)``: the
    last scan; ``t`` ``(B,)`` int64 steps taken this episode; ``keys`` the envs' stream keys
    (``models.rng``); ``info_logdet`` ``(B,)``: log det of the position information;
    ``track_status`` ``(B,)`` ``tracking.TRACK_STATUS`` records (int64 counters by name, see
    ``World.team()``) and ``nis_window`` ``(B, W, 2)``: the windowed NIS test's (NIS, dof) per
    step with a scan; ``start_range`` ``(B, N)``: each UAV's range to the true target at reset,
    the arrival corridor's start (``rules.py``); ``truth_aux`` ``(B, k)``: the true motion's own
    extra states (its entry's ``aux_states``; k = 0 for the built-ins).
    """

    uav_pos: np.ndarray
    uav_heading: np.ndarray
    uav_speed: np.ndarray
    truth: np.ndarray
    x: np.ndarray
    P: np.ndarray
    Y: np.ndarray
    z: np.ndarray
    detected: np.ndarray
    t: np.ndarray
    keys: np.ndarray
    info_logdet: np.ndarray
    track_status: np.ndarray
    nis_window: np.ndarray
    start_range: np.ndarray
    truth_aux: np.ndarray


class StepConstants(NamedTuple):
    """A scenario's constants as the step kernel takes them, fixed when the World is built.

    Each field is the ``Scenario`` field of the same name, except the derived ones below.

    ``a = 1/sigma_r^2`` and ``inv_st2 = 1/sigma_theta^2``: the scans' information weights;
    ``pi``, ``pj``: the indices of x and y in the filter state; ``reward_code``, ``truth_code``:
    the selected entries (``sensor_code`` the scenario's ``sensors.SENSOR_TABLE`` entry);
    ``truth_draws``: the true motion's ``noise_draws``. (Flat, not nested:
    numba's threaded loop cannot pass a record inside a record.)
    """

    dt: float
    omega_max: float
    v_min: float
    v_max: float
    sigma_r: float
    sigma_theta: float
    max_range: float
    p_detect: float
    fov: float
    min_separation: float
    separation_penalty: float
    keepout_radius: float
    keepout_penalty: float
    v_cruise: float
    arrival_radius: float
    arrival_slack: float
    arrival_grace: float
    arrival_closing: float
    arrival_penalty: float
    reward_scale: float
    comm_range: float
    p_link: float
    comm_delay: float
    a: float
    inv_st2: float
    min_fuse_range: float
    pi: int
    pj: int
    reward_code: int
    truth_code: int
    truth_draws: int
    sensor_code: int


class StepModels(NamedTuple):
    """The models a step runs: filter ``(F, Q)``, the true motion's per-axis ``(F_true, L_true,
    schedule)``, the reward and true-motion tables' entry points (``VariantTable.addresses``, as
    the World took them) and the selected entries' parameter arrays (``Variant.param_values`` of
    the scenario's values); the sensor table's measurement entry points ``sensors`` and its
    information, Jacobian and weight entry points ``sensor_funcs`` (``sensors.sensor_functions``);

    The kernel reads this record; it travels packed (:class:`PackedModels`, :func:`pack_models`),
    and the track options (a ``tracking.TrackParams``) and the filter's size token ``dims``
    (``information_filter.dims``) travel beside it: numba's threaded loop cannot pass a tuple
    inside a record.
    """

    F: np.ndarray
    Q: np.ndarray
    F_true: np.ndarray
    L_true: np.ndarray
    schedule: np.ndarray
    rewards: np.ndarray
    truths: np.ndarray
    reward_params: np.ndarray
    truth_params: np.ndarray
    sensors: np.ndarray
    sensor_funcs: np.ndarray
    sensor_params: np.ndarray


class PackedModels(NamedTuple):
    """A :class:`StepModels` as the kernel call takes it: two arrays and their sizes.

    Every array a compiled call takes costs its unboxing (~0.1 us an array measured, a tenth of
    a lone env's step for a dozen); packed, the models are two. ``numbers``: ``F``, ``Q``,
    ``F_true``, ``L_true``, ``schedule``, ``reward_params``, ``truth_params``, ``sensor_params``
    flat, in that order; ``entry_points`` ``(rows, 6)`` int64, read-only: the rows of ``rewards``,
    ``truths``, ``sensors`` (columns 0, 1) and ``sensor_funcs``, in that order.
    :func:`unpack_models` gives the record back as views.
    """

    numbers: np.ndarray
    entry_points: np.ndarray
    n_states: int
    k_true: int
    schedule_rows: int
    n_reward_params: int
    n_truth_params: int
    n_sensor_params: int
    n_rewards: int
    n_truths: int
    n_sensors: int


#: :class:`StepModels` fields by where :class:`PackedModels` keeps them
_PACKED_NUMBERS = ("F", "Q", "F_true", "L_true", "schedule", "reward_params", "truth_params", "sensor_params")
_PACKED_ENTRY_POINTS = ("rewards", "truths", "sensors", "sensor_funcs")


def pack_models(models: StepModels) -> PackedModels:
    """The :class:`PackedModels` of ``models`` (copies; :func:`unpack_models` inverts it)."""
    if set(_PACKED_NUMBERS + _PACKED_ENTRY_POINTS) != set(StepModels._fields):
        raise TypeError("pack_models does not cover StepModels' fields: a new field needs its place in both")
    n, k = models.F.shape[0], models.F_true.shape[0]
    shapes = dict(F=(n, n), Q=(n, n), F_true=(k, k), L_true=(k, k), schedule=(len(models.schedule), 4))
    for name, shape in shapes.items():
        if getattr(models, name).shape != shape:
            raise ValueError(f"StepModels.{name} is {getattr(models, name).shape}, packing expects {shape}")
    numbers = np.concatenate([np.asarray(getattr(models, f), dtype=np.float64).ravel() for f in _PACKED_NUMBERS])
    width = models.sensor_funcs.shape[1]
    rows = []
    for f in _PACKED_ENTRY_POINTS:
        a = np.asarray(getattr(models, f), dtype=np.int64)
        rows.append(np.pad(a, ((0, 0), (0, width - a.shape[1]))))
    entry_points = np.ascontiguousarray(np.vstack(rows))
    entry_points.flags.writeable = False  # a wrong address is a crash, not an error
    return PackedModels(
        numbers,
        entry_points,
        n,
        k,
        len(models.schedule),
        len(models.reward_params),
        len(models.truth_params),
        len(models.sensor_params),
        len(models.rewards),
        len(models.truths),
        len(models.sensors),
    )


@njit(cache=True, inline="always")
def unpack_models(p):
    """The :class:`StepModels` of a :class:`PackedModels` (as a plain tuple), as views of its two
    arrays (compiled; in the field order :func:`pack_models` wrote)."""
    v, e = p[0], p[1]
    n, k, rows, nr, nt, ns, er, et, es = p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10]
    o1 = n * n
    o2 = o1 + n * n
    o3 = o2 + k * k
    o4 = o3 + k * k
    o5 = o4 + 4 * rows
    o6 = o5 + nr
    o7 = o6 + nt
    return StepModels(
        v[0:o1].reshape((n, n)),
        v[o1:o2].reshape((n, n)),
        v[o2:o3].reshape((k, k)),
        v[o3:o4].reshape((k, k)),
        v[o4:o5].reshape((rows, 4)),
        e[0:er],
        e[er : er + et],
        v[o5:o6],
        v[o6:o7],
        e[er + et : er + et + es],
        e[er + et + es : er + et + 2 * es],
        v[o7 : o7 + ns],
    )


@njit(cache=True)
def _inverse_square(v):
    # compiled, so the weights round exactly as the kernels always computed them
    return 1.0 / v**2


@njit(cache=True)
def _hold(a, b):
    # a use of arrays whose borrowed views (variants.borrow) a kernel reads until here
    return a.size + b.size


@njit(cache=True, error_model="numpy")
def _advance_envs(b0, b1, n_steps, horizon, actions, state, last_reward, total, consts, models, track, dims, net):
    """``n_steps`` steps of envs ``b0 .. b1 - 1``, each stopping at step ``horizon`` (an env of a
    batch reset later keeps stepping when an older one stops), updating the state arrays in place.

    ``actions`` ``(B, N, 2)``; ``state``, ``consts``, ``models``: plain tuples in the field order
    of :class:`WorldState`, :class:`StepConstants`, :class:`PackedModels` (rebuilt as records
    here: numba types a plain tuple in C, a named one in Python at ~10 us a call); ``track``: the
    ``tracking.TrackParams`` as a plain tuple, likewise; ``dims``: the filter's size token;
    ``net``: None on a perfect network (the branch below is compiled out), else the
    ``decentralised.NetworkState`` as a plain tuple, whose per-UAV filters step after the fused one.
    ``last_reward`` gets each env's reward of the last step, ``total`` the sum over the steps (an
    env that takes no step, being at the horizon, gets 0 for both).
    """
    s, c, m = WorldState(*state), StepConstants(*consts), unpack_models(models)
    tp = TrackParams(*track)
    N = s.uav_heading.shape[1]
    n = s.x.shape[1]
    pi, pj = c.pi, c.pj
    # every array that goes into a record is borrowed (variants.borrow): the records cost no
    # reference counts (~0.5 us an env-step otherwise); the arrays live for the whole call
    sensor_params = borrow(m.sensor_params)
    sm = ScanModel(pi, pj, c.a, c.inv_st2, c.min_fuse_range, c.sensor_code, borrow(m.sensor_funcs), sensor_params)
    scratch_owner = filter_scratch(n, N)
    scratch = FilterScratch(
        borrow(scratch_owner.L), borrow(scratch_owner.Linv), borrow(scratch_owner.FP), borrow(scratch_owner.x_lin),
        borrow(scratch_owner.use2),
    )  # fmt: skip  # held to the end, as below
    x_pred, P_pred, Y_pred = np.empty(n), np.empty((n, n)), np.empty((n, n))
    prior = Estimate(borrow(x_pred), borrow(P_pred), borrow(Y_pred))  # held to the end, as below
    motion = LinearMotion(borrow(m.F), borrow(m.Q))
    limits = UavLimits(c.dt, c.omega_max, c.v_min, c.v_max)
    new_truth_owner, truth_noise_owner, scan_noise_owner = (
        np.empty(6), np.empty(c.truth_draws), np.empty(s.z.shape[2] * N)
    )  # fmt: skip
    truth_noise, scan_noise = borrow(truth_noise_owner), borrow(scan_noise_owner)  # the owners are held to the end
    n_aux = s.truth_aux.shape[1]
    new_aux_owner = np.empty(n_aux)
    new_truth, new_aux = borrow(new_truth_owner), borrow(new_aux_owner)
    stride = np.uint64(rng.STEP_STRIDE)
    truth_step = as_truth_step(m.truths[c.truth_code, 0], m.truths[c.truth_code, 1])
    own_code = max(c.sensor_code, 0)  # a mixed team (MIXED, -1) measures per entry below, not through this one
    measure = as_measure(m.sensors[own_code, 0], m.sensors[own_code, 1])
    # the arrays taken out of the records once: a field read inside the loops costs a reference
    # count each time (measured ~2 ns a read; ~5 % of a step with the reads in the loops)
    F_true, L_true, schedule, rewards = m.F_true, m.L_true, m.schedule, m.rewards
    reward_params, truth_params = borrow(m.reward_params), borrow(m.truth_params)
    F_true, L_true, schedule, rewards = borrow(F_true), borrow(L_true), borrow(schedule), borrow(rewards)
    t, info_logdet = s.t, s.info_logdet
    if net is not None:
        # the update's records hold borrowed views only (no reference counts per UAV and step);
        # the owners are held to the end, as below
        net_x, net_P, net_Y, net_use = np.empty(n), np.empty((n, n)), np.empty((n, n)), np.empty(N, np.bool_)
        net_work = NetworkWork(Estimate(borrow(net_x), borrow(net_P), borrow(net_Y)), scratch, borrow(net_use))
        net_step = NetworkStep(
            dims, motion, sm, tp, int(c.comm_delay), c.comm_range, c.p_link, borrowed_network(net),
            net_work,
        )  # fmt: skip
    # the batch's arrays borrowed once: a view of a borrowed array holds no reference either, so
    # each env's rows below cost no atomic reference counts (two dozen an env-step otherwise)
    uav_pos, uav_heading, uav_speed, truth, acts = (
        borrow(s.uav_pos), borrow(s.uav_heading), borrow(s.uav_speed), borrow(s.truth), borrow(actions)
    )  # fmt: skip
    xs, Ps, Ys, zs, dets = borrow(s.x), borrow(s.P), borrow(s.Y), borrow(s.z), borrow(s.detected)
    tks, niss, r0s, auxs = borrow(s.track_status), borrow(s.nis_window), borrow(s.start_range), borrow(s.truth_aux)
    for b in range(b0, b1):
        pos_b, hd_b, sp_b, tr_b, act_b = uav_pos[b], uav_heading[b], uav_speed[b], truth[b], acts[b]
        x_b, P_b, Y_b, z_b, det_b = xs[b], Ps[b], Ys[b], zs[b], dets[b]
        tk_b, nis_b, r0_b, aux_b = tks[b], niss[b], r0s[b], auxs[b]
        scans_b, post_b = Scans(pos_b, z_b, det_b), Estimate(x_b, P_b, Y_b)
        track_b = TrackState(tk_b, nis_b)
        key = s.keys[b]
        lkey = link_key(key) if net is not None else key  # the env's link stream, derived once
        tot = 0.0
        last_reward[b] = 0.0
        for _ in range(n_steps):
            if t[b] >= horizon:
                break
            for i in range(N):
                pos_b[i, 0], pos_b[i, 1], hd_b[i], sp_b[i] = uav_step_one(
                    pos_b[i, 0], pos_b[i, 1], hd_b[i], act_b[i, 0], act_b[i, 1], limits
                )
            counter = np.uint64(t[b] + 1) * stride
            tctx = TruthContext(
                F_true, L_true, schedule, c.dt, tr_b, aux_b, t[b] * c.dt, pos_b, key, counter, truth_noise
            )
            if c.truth_code == LINEAR_TRUTHS[0] or c.truth_code == LINEAR_TRUTHS[1]:
                linear_gaussian_step(tctx, truth_params, new_truth, new_aux)  # directly, as the sensor below
            else:
                truth_step(tctx, truth_params, new_truth, new_aux)
            for q in range(6):
                tr_b[q] = new_truth[q]
            for q in range(n_aux):
                aux_b[q] = new_aux[q]
            sctx = ScanContext(
                key, counter, pos_b, tr_b[0], tr_b[3], c.sigma_r, c.sigma_theta, c.max_range, c.p_detect, scan_noise
            )
            if c.sensor_code == sensors.RANGE_BEARING:  # the built-in called directly, not through its address
                sensors.measure_one(sctx, z_b, det_b)
            elif c.sensor_code == sensors.MIXED:
                sensors.measure_mixed(sctx, sensor_params, z_b, det_b)  # the entry's own arguments
            else:
                measure(sctx, sensor_params, z_b, det_b)
            if c.fov < TWO_PI:  # a sector sensor: a target outside it is not detected
                sensors.field_of_view_one(pos_b, hd_b, tr_b[0], tr_b[3], c.fov, det_b)
            predict_one(dims, post_b, motion, prior, scratch)
            track_update_one(dims, prior, scans_b, sm, tp, track_b, post_b, scratch)
            t[b] += 1
            if net is not None:
                network_update_one(net_step, b, t[b], lkey, scans_b, hd_b, sp_b)
            prev, info_logdet[b] = info_logdet[b], info_logdet_one(P_b, pi, pj)
            rctx = RewardContext(
                x_b, P_b, pi, pj, info_logdet[b], prev, pos_b, hd_b, sp_b, act_b, tr_b, aux_b, z_b, det_b, r0_b,
                t[b] * c.dt, c.dt, c.a, c.inv_st2, sm,
            )  # fmt: skip
            last_reward[b] = reward_one(rewards, c.reward_code, reward_params, rctx, c)
            tot += last_reward[b]
        total[b] = tot
    _hold(truth_noise_owner, scan_noise_owner)  # numba frees an array after its last use: this is it
    _hold(new_truth_owner, new_aux_owner)
    _hold(x_pred, P_pred) + _hold(Y_pred, Y_pred)  # prior's owners: predict_one writes them through prior
    _hold(scratch_owner.L, scratch_owner.use2)  # the record, and so each of its arrays
    if net is not None:
        _hold(net_x, net_P) + _hold(net_Y, net_use)


@njit(cache=True, error_model="numpy", parallel=True)
def _advance_threads(n_chunks, n_steps, horizon, actions, state, last_reward, total, consts, models, track, dims, net):
    """:func:`_advance_envs` on ``n_chunks`` contiguous slices of the batch, one per thread."""
    B = actions.shape[0]
    for k in prange(n_chunks):
        b0, b1 = k * B // n_chunks, (k + 1) * B // n_chunks
        _advance_envs(b0, b1, n_steps, horizon, actions, state, last_reward, total, consts, models, track, dims, net)


#: Envs per thread under ``threads=None`` (fewer envs: one thread). A thread's slice must outlast
#: an OS time slice (~4 ms; a step is ~1 us an env): on a shared machine a thread the OS takes
#: away mid-step holds up the whole step, and with 2 threads on 2 busy cores 1024 envs ran at
#: half the rate of 1 thread, 4096 at about the same (benchmarks/bench_vector.py, load ~7)
ENVS_PER_THREAD = 1024


def auto_threads(n_envs: int) -> int:
    """Threads a step of ``n_envs`` envs uses under ``threads=None``: one per :data:`ENVS_PER_THREAD`
    envs, at most numba's thread count (``NUMBA_NUM_THREADS``, or ``numba.set_num_threads``);
    1, numba's pool never started, for a batch smaller than two threads' share."""
    if n_envs < 2 * ENVS_PER_THREAD:
        return 1
    import numba

    return max(1, min(numba.get_num_threads(), n_envs // ENVS_PER_THREAD))


def run_threaded(kernel, *args):
    """``kernel(*args)``, a ``parallel=True`` kernel, keeping PyTorch's thread count as it was.

    numba's OpenMP layer shares the OpenMP runtime with PyTorch, and starting its pool resets
    the thread count: keep the one a learner set.
    """
    torch = sys.modules.get("torch")
    before = torch.get_num_threads() if torch is not None else None
    out = kernel(*args)
    if torch is not None and torch.get_num_threads() != before:
        torch.set_num_threads(before)
    return out


class _StateArray:
    """A :class:`World` attribute that is a field of its :class:`WorldState`.

    Set-only (no ``__get__``): a read finds the World's own array at plain attribute speed. An
    assignment must keep what the compiled step was typed for and indexes by (dtype, shape,
    C order, writeable): anything else would recompile it or write out of bounds, so it is
    refused naming the field; the new array then replaces the old one in the record.
    """

    def __init__(self, name: str):
        self.name = name

    def __set__(self, world: World, value) -> None:
        old = world._state._asdict()[self.name]
        if not (
            isinstance(value, np.ndarray)
            and value.dtype == old.dtype
            and value.shape == old.shape
            and value.flags.c_contiguous
            and value.flags.writeable
        ):
            got = f"{value.dtype}{value.shape}" if isinstance(value, np.ndarray) else type(value).__name__
            raise ValueError(
                f"World.{self.name} must stay a writeable C-contiguous {old.dtype}{old.shape} array "
                f"(the step updates it in place), got {got}; assign into it (world.{self.name}[...] = v) instead"
            )
        world._own(world._state._replace(**{self.name: value}))


def _readonly(view: np.ndarray) -> np.ndarray:
    # views of the state arrays: cheap, and callers cannot corrupt the World through them
    view.flags.writeable = False
    return view


class World:
    """Batched state of ``n_envs`` copies of one scenario.

    Arrays (B envs, N UAVs, n filter states):
        uav_pos ``(B, N, 2)``, uav_heading ``(B, N)``, uav_speed ``(B, N)``;
        truth ``(B, 6)`` as ``[x, vx, ax, y, vy, ay]``; truth_aux ``(B, k)`` the true motion's own states;
        x ``(B, n)``, P and Y ``(B, n, n)``: the fused estimate, covariance, information;
        t ``(B,)`` steps taken this episode; z ``(B, N, 2)`` and detected ``(B, N)``: last scan;
        track_status ``(B,)`` ``tracking.TRACK_STATUS`` records and nis_window ``(B, W, 2)``: the
        track status (:class:`WorldState` has every field; ``state`` is the record itself).

    Steps and resets update these arrays in place: copy what you keep (``team()``,
    ``truth_state()`` and the env faces' observations and infos are copies already).

    ``threads``: CPU threads a step (and ``observations.observe``) may use (worth it from a few
    dozen envs on idle cores, from thousands on busy ones; on 2 cores a learner's own work
    suffers from a second busy thread, so training defaults to 1); ``None``:
    :func:`auto_threads` of the batch size.
    """

    def __init__(self, scenario: Scenario, num_envs: int = 1, threads: int | None = 1):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if threads is not None and (
            not isinstance(threads, (int, np.integer)) or isinstance(threads, bool) or threads < 1
        ):
            raise ValueError(f"threads must be a positive integer, got {threads!r} (or None: from the batch size)")
        #: CPU threads a step may use (envs split into that many slices); any value gives the same numbers
        self.threads = auto_threads(int(num_envs)) if threads is None else int(threads)
        sc = self.scenario = scenario
        #: B, the number of envs; N, the UAVs per env
        B, N = self.n_envs, self.n_uavs = int(num_envs), sc.n_uavs
        #: the filter's motion model (the scenario's ``filter_model`` entry of ``targets.FILTER_TABLE``)
        self.motion_model = filter_model(sc)
        #: the true target motion (the scenario's ``target_truth`` entry of ``targets.TRUTH_TABLE``)
        self.truth_motion = TrueMotion(sc.target_truth, sc.dt, params=sc.truth_params, **motion_params(sc))
        n = self.motion_model.dim
        #: each UAV's sensor (its ``sensors.SENSOR_TABLE`` entry), and the team's: the entry of a
        #: one-entry team, None where the UAVs fly different entries (``Scenario.mixed_sensors``)
        self.sensors = tuple(sensor_entry(name) for name in sc.sensors)
        self.sensor = None if sc.mixed_sensors else self.sensors[0]
        #: the team's sensor parameter array, as the kernel reads it: a one-entry team's values of
        #: ``sensor_params``, a mixed team's per-UAV table and entries' defaults (``sensors.team_sensor_params``)
        self.sensor_params = team_sensor_params(sc.sensors, sc.sensor_params or None)
        #: the width of a scan ``z``: the widest entry's ``dim`` (a narrower entry's rows end in NaN)
        self.scan_dim = team_dim(sc.sensors)
        self.last_reward = np.zeros(B)
        self._own(
            WorldState(
                uav_pos=np.zeros((B, N, 2)),
                uav_heading=np.zeros((B, N)),
                uav_speed=np.zeros((B, N)),
                truth=np.zeros((B, 6)),
                x=np.zeros((B, n)),
                P=np.tile(np.eye(n), (B, 1, 1)),
                Y=np.tile(np.eye(n), (B, 1, 1)),
                z=np.zeros((B, N, self.scan_dim)),
                detected=np.zeros((B, N), dtype=bool),
                t=np.zeros(B, dtype=np.int64),
                keys=rng.keys_from_seeds([None] * B),
                info_logdet=np.zeros(B),
                track_status=tracking.track_status(B),
                nis_window=np.zeros((B, sc.track_nis_window, 2)),
                start_range=np.zeros((B, N)),
                truth_aux=np.zeros((B, self.truth_motion.aux_states)),
            )
        )
        # what the step kernel takes, fixed at construction like the models (a snapshot of the tables)
        self._reward_table = REWARD_TABLE.addresses()  # held: the kernel calls into these entries
        self._sensor_table = SENSOR_TABLE.addresses()
        self._sensor_snapshots = tuple(SENSOR_TABLE.addresses(f) for f in SENSOR_FUNCTIONS)  # held, as above
        self._sensor_funcs = np.ascontiguousarray(np.hstack([snap.addresses for snap in self._sensor_snapshots]))
        self._sensor_funcs.flags.writeable = False
        reward_entry = REWARD_TABLE[sc.reward]
        #: the selected reward's parameter array (its declared defaults under ``Scenario.reward_params``)
        self.reward_params = reward_entry.param_values(sc.reward_params, REWARD_TABLE.field)
        a, inv_st2 = _inverse_square(float(sc.sigma_r)), _inverse_square(float(sc.sigma_theta))
        i, j = self.motion_model.pos_idx
        tm = self.truth_motion
        derived = dict(
            a=a,
            inv_st2=inv_st2,
            min_fuse_range=max(float(sc.min_fuse_range), 0.0),
            pi=int(i),
            pj=int(j),
            reward_code=reward_entry.code,
            truth_code=tm.code,
            truth_draws=tm.noise_draws,
            sensor_code=sensors.MIXED if sc.mixed_sensors else self.sensor.code,
        )
        # every other field is the scenario's field of that name: a new constant is one field there
        consts = StepConstants(
            **{f: derived[f] if f in derived else float(getattr(sc, f)) for f in StepConstants._fields}
        )
        models = StepModels(
            self.motion_model.F,
            self.motion_model.Q,
            tm.F_axis,
            tm.L_axis,
            tm.schedule,
            self._reward_table.addresses,
            tm.table.addresses,
            self.reward_params,
            tm.params,
            self._sensor_table.addresses,
            self._sensor_funcs,
            self.sensor_params,
        )
        #: the track-management options the step runs (the scenario's, see :meth:`_track_params`)
        self.track_params = self._track_params(sc)
        packed = pack_models(models)
        # the World's parameter arrays are the ones the kernel reads (views of the packed numbers)
        views = unpack_models(tuple(packed))
        self.reward_params, self.sensor_params = views.reward_params, views.sensor_params
        # (consts, models, track, dims) as the kernels take them: the records as plain tuples
        self._kernel_args = (tuple(consts), tuple(packed), tuple(self.track_params), information_filter.dims(n))
        #: the per-UAV filters and message buffers (``decentralised.NetworkState``) of a scenario
        #: whose network is not perfect (``Scenario.networked``); None on a perfect one, where every
        #: UAV's filter is the fused one (``x``, ``P``, ``Y``) bit for bit and only that one runs
        self.network = None
        if sc.networked:
            self.network = network_state(
                B, N, n=n, dz=self.scan_dim, window=sc.track_nis_window, delay=int(sc.comm_delay)
            )
        self._net_args = None if self.network is None else tuple(self.network)
        self.episode = np.zeros(B, dtype=np.int64)
        #: ``(B,)`` True once an env has been reset: the arrays above are placeholders before that
        self.started = np.zeros(B, dtype=bool)
        self._all_started = False

    def _own(self, state: WorldState) -> None:
        # the record the kernel steps and, for plain-speed reads, each array as an attribute
        self._state = state
        self._state_args = tuple(state)  # as the kernel takes it: a plain tuple (typed in C)
        self.__dict__.update(state._asdict())
        #: ``(B, len(tracking.TRACK_STATUS.names))`` int64 view of :attr:`track_status`, one column a
        #: field in declaration order (``tracking.status_columns``). Made here, once: numpy's view of a
        #: structured array costs ~1 us, and the team picture copies the status every decision
        self.status_columns = tracking.status_columns(state.track_status)

    @property
    def state(self) -> WorldState:
        """The arrays a step updates, as one :class:`WorldState` (each is also this World's
        attribute of that name; assigning one, ``world.P = ...``, replaces it in the record)."""
        return self._state

    def _track_params(self, sc: Scenario) -> tracking.TrackParams:
        # a team none of whose scans fixes a point cannot initiate: no converted update, no restart
        tp = sc.track_params()
        if not any(entry.options["initiates"] for entry in self.sensors):
            tp = tp._replace(init_index=np.inf, reinit_gated=np.inf)
        return tp

    #: What an episode in flight is: the kernel's state arrays and the episode bookkeeping
    #: (everything else is rebuilt from the scenario; the tables' entry points are per process)
    EPISODE_ARRAYS = (*WorldState._fields, "last_reward", "episode", "started")

    def _episode_arrays(self) -> dict[str, np.ndarray]:
        # EPISODE_ARRAYS, and on a networked World its NetworkState's arrays as "network.<field>"
        out = {k: getattr(self, k) for k in self.EPISODE_ARRAYS}
        if self.network is not None:
            out.update({f"network.{k}": v for k, v in self.network._asdict().items()})
        return out

    def snapshot(self) -> dict[str, np.ndarray]:
        """Copies of the arrays that make the episodes in flight (:data:`EPISODE_ARRAYS`, and a
        networked World's ``network.*`` arrays): with :meth:`restore` on a World of the same
        scenario and size, the next steps are bit-identical."""
        return {k: v.copy() for k, v in self._episode_arrays().items()}

    def restore(self, snap: dict[str, np.ndarray]) -> None:
        """Load a :meth:`snapshot` (of a World of the same scenario and number of envs) in place."""
        for k, dst in self._episode_arrays().items():
            if k not in snap:
                raise ValueError(f"snapshot lacks {k!r} (a snapshot of a World of another scenario?)")
            src = np.asarray(snap[k])
            if src.shape != dst.shape or src.dtype != dst.dtype:
                raise ValueError(f"snapshot's {k} is {src.dtype}{src.shape}, this World's {dst.dtype}{dst.shape}")
            dst[...] = src
        self._all_started = bool(self.started.all())

    # -- views -----------------------------------------------------------------
    @property
    def target_xy(self) -> np.ndarray:
        """``(B, 2)`` true target positions (a read-only view)."""
        return _readonly(self.truth[:, ::3])

    @property
    def estimate_xy(self) -> np.ndarray:
        """``(B, 2)`` estimated target positions (a read-only view)."""
        return _readonly(self.x[:, :: self.motion_model.order])

    @property
    def estimate_vel(self) -> np.ndarray:
        """``(B, 2)`` estimated target velocities (a read-only view)."""
        return _readonly(self.x[:, 1 :: self.motion_model.order])

    @property
    def truncated(self) -> np.ndarray:
        """``(B,)`` True where the episode reached the horizon."""
        return self.t >= self.scenario.n_steps

    def uav_states(self) -> np.ndarray:
        """``(B, N, 4)`` as ``[x, y, heading, speed]``."""
        return np.concatenate([self.uav_pos, self.uav_heading[..., None], self.uav_speed[..., None]], axis=-1)

    def team(self, uav: int | None = None) -> TeamPicture:
        """The picture a real team shares: its own states, the fused estimate and its track status
        (batched; a :class:`~uavtrack_env.team.TeamPicture` of copies, fields documented there).

        On a network (``Scenario.networked``) no UAV holds that picture: ``team(uav=i)`` is UAV
        ``i``'s own (its filter, the partner states it last received and their ``state_age``), and
        ``team()`` the fused one, what a perfect network would give (a reference for evaluation;
        ``baselines.make_policy`` flies each UAV from its own picture). On a perfect network they
        are one picture."""
        return TeamPicture.of(self, uav)

    def pictures(self) -> tuple[TeamPicture, ...]:
        """Every UAV's own picture, ``(team(uav=0), ..., team(uav=N-1))`` (one shared object, N times,
        on a perfect network)."""
        if self.network is None:
            return (TeamPicture.of(self),) * self.n_uavs
        return tuple(TeamPicture.of(self, i) for i in range(self.n_uavs))

    def truth_state(self) -> np.ndarray:
        """``(B, n)`` true target states in the filter's ordering (a copy; evaluation only)."""
        return truth_in_model_order(self.truth, self.motion_model).copy()

    # -- dynamics ----------------------------------------------------------------
    def reset(self, seeds: Sequence[int | None] | None = None, mask: np.ndarray | None = None) -> None:
        """Start new episodes in the envs selected by ``mask`` (all by default).

        ``seeds``: one int (or None) per selected env, fixing its stream; ``None`` as a
        whole continues each env's stream with a new episode key (fresh entropy for an
        env never seeded).
        """
        sc, N = self.scenario, self.n_uavs
        idx = np.arange(self.n_envs) if mask is None else np.flatnonzero(mask)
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
        # one block of normals from a second key (rng.reset_layout says which draw is which)
        g = rng.normal(rng.derive_keys(keys, rng.RESET_SALT), np.zeros(B, dtype=np.uint64), rng.reset_draws(N))
        part = rng.reset_layout(N)
        pos = sc.starts[None] + sc.start_jitter_xy * g[:, part["start_xy"]].reshape(B, N, 2)
        heading = kinematics.wrap_angle(sc.uav_heading0 + sc.start_jitter_heading * g[:, part["start_heading"]])
        truth = np.zeros((B, 6))
        txy = np.asarray(sc.target_xy0)[None] + sc.target_jitter_xy * g[:, part["target_xy"]]
        v0 = sc.target_velocity0
        truth[:, 0], truth[:, 3] = txy[:, 0], txy[:, 1]
        truth[:, 1], truth[:, 4] = v0[0], v0[1]
        aux = self.truth_motion.initial_state(truth, keys)  # the entry's hook (the manoeuvre's acceleration)
        txy = np.ascontiguousarray(truth[:, ::3])  # where the hook left the target
        counter = np.zeros(B, dtype=np.uint64)
        z, det = sensors.measure(
            keys, counter, pos, txy, sc.sigma_r, sc.sigma_theta, max_range=sc.max_range, p_detect=sc.p_detect,
            sensor=sc.sensor, params=None if sc.mixed_sensors else self.sensor_params,
        )  # fmt: skip
        sensors.field_of_view(pos, heading, txy, fov=sc.fov, detected=det)
        cue = txy + sc.cue_std * g[:, part["cue_xy"]]
        x, Y, P = tracking.initialise(
            pos,
            z,
            det,
            model=self.motion_model,
            sigma_r=sc.sigma_r,
            sigma_theta=sc.sigma_theta,
            vel_std=sc.init_vel_std,
            acc_std=sc.init_acc_std,
            fallback_xy=cue,
            fallback_std=sc.cue_std,
            iterate_index=sc.track_iterate_index,
            iterations=sc.track_iterations,
            min_fuse_range=sc.min_fuse_range,
            sensor=sc.sensor,
            sensor_params=sc.sensor_params,
        )
        self.uav_pos[idx], self.uav_heading[idx], self.uav_speed[idx] = pos, heading, sc.v_cruise
        self.truth[idx], self.x[idx], self.Y[idx], self.P[idx] = truth, x, Y, P
        self.truth_aux[idx] = aux
        self.z[idx], self.detected[idx] = z, det
        self.t[idx] = 0
        self.info_logdet[idx] = position_information_logdet(P, self.motion_model)
        self.track_status[idx] = 0
        self.track_status["since"][idx] = np.where(det.any(axis=1), 0, 1)
        self.nis_window[idx] = 0.0
        self.start_range[idx] = rules.ranges(pos, txy)
        if self.network is not None:  # every UAV's filter starts as the fused one just set
            reset_network(
                self.network, idx, x=x, P=P, Y=Y, status=self.track_status[idx], info_logdet=self.info_logdet[idx],
                uav_states=self.uav_states()[idx], z=z, detected=det,
            )  # fmt: skip
        self.started[idx] = True

    def act(self, actions: np.ndarray, on_substep: Callable[[World], None] | None = None) -> np.ndarray:
        """Apply one decision ``(B, N, 2)`` for ``action_repeat`` steps, each env stopping at
        the horizon (so in a batch reset at different times every env takes its own
        ``min(action_repeat, steps left)``).

        Returns each env's team reward summed over the steps it took. ``on_substep(world)`` is
        called after each step (the env faces use it to record tracks for rendering).
        ``RuntimeError`` if an env is at the horizon already: reset it first.
        """
        actions = self._check_actions(actions)
        self._check_horizon()
        n = self.scenario.action_repeat
        if on_substep is None:
            return self._advance(actions, n)
        n = min(n, self.scenario.n_steps - int(self.t.min()))
        total = np.zeros(self.n_envs)
        for _ in range(n):
            total += self._advance(actions, 1)
            on_substep(self)
        return total

    def _check_horizon(self) -> None:
        # stepping past the horizon would run the models beyond the episode (and its
        # bookkeeping) with no sign of it: refuse, naming the env
        horizon = self.scenario.n_steps
        if int(self.t.max()) >= horizon:
            b = int(np.flatnonzero(self.t >= horizon)[0])
            raise RuntimeError(
                f"env {b} of the World is at the horizon ({horizon} steps): reset it before stepping "
                "(world.reset(mask=world.truncated))"
            )

    def _check_actions(self, actions) -> np.ndarray:
        """``(B, N, 2)`` finite real actions as contiguous float64; ``ValueError`` naming env and UAV.

        The batched path (policies, the leaderboard) gets the same checks as the env faces:
        a NaN would otherwise fly the UAVs to NaN positions and score as a number.
        """
        shape = (self.n_envs, self.n_uavs, 2)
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
        shape = (self.n_envs, self.n_uavs)
        actions = np.stack([np.broadcast_to(turn_frac, shape), np.broadcast_to(speed_frac, shape)], axis=-1)
        actions = self._check_actions(actions)
        self._check_horizon()
        return self._advance(actions, 1)

    def _advance(self, actions: np.ndarray, n_steps: int) -> np.ndarray:
        # in place, as reset() does: a fresh copy of every array per step cost more than the
        # step itself for a small batch
        state = self._state_args
        last, total = np.empty(self.n_envs), np.empty(self.n_envs)
        chunks = min(self.threads, self.n_envs)
        horizon = self.scenario.n_steps
        args = (n_steps, horizon, actions, state, last, total, *self._kernel_args, self._net_args)
        if chunks > 1:
            run_threaded(_advance_threads, chunks, *args)
        else:
            _advance_envs(0, self.n_envs, *args)
        self.last_reward = last
        return total


for _name in WorldState._fields:
    setattr(World, _name, _StateArray(_name))  # reads stay plain; assignments keep the record whole
del _name
