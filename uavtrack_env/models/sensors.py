"""The sensors on every UAV: a table of sensor models, range/bearing built in (docs/model.md §1.3,
paper §2.4), with its bearing-only and range-only parts beside it.

    z_i = [r_i, theta_i] + v_i,   r_i = |p_t - p_i|,
    theta_i = atan2(y_t - y_i, x_t - x_i),   v_i ~ N(0, diag(sigma_r^2, sigma_theta^2))

Arrays carry batch axes first: UAV positions ``(B, N, 2)``, target positions ``(B, 2)``.

:data:`SENSOR_TABLE` holds the sensor models on the footing of the other variant tables
(``Scenario.sensor`` names an entry, ``Scenario.sensor_params`` / ``--set sensor.NAME=V`` its
declared parameters). An entry gives, each compiled for the table's signature: the measurement
(its kernel, :data:`MEASURE_SIGNATURE`: one env's scans from a :class:`ScanContext`), its
information entries (``information``, :data:`INFORMATION_SIGNATURE`: ``H^T R^-1 H`` of one scan
in the position, which summed over the UAVs is the FIM contribution), its Jacobian entries
(``jacobian``, :data:`JACOBIAN_SIGNATURE`), its noise weights (``weights``, the diagonal of
``R^-1``, :data:`WEIGHTS_SIGNATURE`), its measurement dimension (``dim``) and what the
filter's track initiation may do with one scan (``initiates``: True where one scan fixes a point,
converted as a (range, bearing) pair; False leaves initiation to the external cue and switches
the converted update and the restart off). The filter (``filters.scan_information``,
``filters.scan_jacobian``, ``filters.scan_components``), the FIM helpers (:func:`position_information`, ``fim.position_fim``),
the ``fim_logdet`` reward and the PCRLB read the scenario's entry through its ``ScanModel``.
An entry may also give what RHO plans with (docs/model.md §3.3): ``plan_information``
(:data:`PLAN_INFORMATION_SIGNATURE`, the information of a planned scan from the UAV-target
offset, with the planner's range clamp) and its derivative ``plan_information_vjp``
(:data:`PLAN_VJP_SIGNATURE`); ``range_bearing``'s are :func:`planning_information` and
:func:`planning_information_vjp`. RHO refuses an entry without them (:func:`planning_functions`).
An entry declares its measurement components (``components``, one name per row of ``z``, and
``dim`` their number, 1 or 2): ``range_bearing`` is ``("range", "bearing")``; the passive
``bearing_only`` and the ``range_only`` entries (docs/model.md §1.3) are one-component scans whose
Jacobian and weights fill the first row and leave the second zero. The FIM helpers, the optimal
geometry (``fim``), RHO's planning pair and the PCRLB (``metrics.PCRLB(world, sensor=...)``) take
every entry. The filter reads the declaration through the entry's ``component_codes`` (derived
by the table, :func:`component_codes`: range 0, bearing 1 per row of ``z``): its residual is
``z - h`` of each row's component (a bearing wrapped), weighted by the entry's Jacobian and
weights, and its gate and NIS test count ``dim`` degrees of freedom a scan (docs/model.md §1.3,
§6). A World flies every entry whose components are one of :data:`FILTER_COMPONENTS` (range and
bearing, bearing only, range only); one declaring other components (say a Doppler rate) is
refused (:func:`filter_refusal`, :func:`sensor_entry`; ``Scenario`` refuses it before any work).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, types

from ..variants import TableSnapshot, VariantTable, entry_points, function_caster
from . import rng as _rng
from .kinematics import wrap_scalar

#: Ranges below this [m] are clamped in Jacobians: the bearing derivative is 1/r.
RANGE_EPS = 1e-6
#: Offsets of the measurement-noise and detection draws inside a step's random block, and
#: the largest team they serve (aliases of the layout in ``models.rng``, which owns it).
NOISE_STREAM = _rng.SCAN_STREAM
DETECT_STREAM = _rng.DETECT_STREAM
MAX_UAVS = _rng.MAX_UAVS


def range_bearing(uav_xy: np.ndarray, target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free ``(r, theta)`` of the target seen from each UAV, each ``(..., N)``."""
    d = target_xy[..., None, :] - uav_xy
    return np.hypot(d[..., 0], d[..., 1]), np.arctan2(d[..., 1], d[..., 0])


@njit(cache=True, error_model="numpy")
def information_entries(r, c, s, a, inv_st2):
    """``(j00, j01, j11)`` of one scan's ``H^T R^-1 H = a u u^T + b n n^T`` (scalars).

    ``u = (c, s)`` is the line of sight, ``n = (-s, c)``, ``a = 1/sigma_r^2`` and
    ``b = inv_st2 / r^2`` with ``inv_st2 = 1/sigma_theta^2`` (range clamped at RANGE_EPS).
    """
    rr = max(r, RANGE_EPS)
    b = inv_st2 / (rr * rr)
    return a * c * c + b * s * s, (a - b) * c * s, a * s * s + b * c * c


@njit(cache=True, error_model="numpy")
def jacobian_entries(r, c, s):
    """``d[r, theta]/d[x_t, y_t]`` of one scan as ``(h00, h01, h10, h11)``: rows ``u``, ``n / r``."""
    rr = max(r, RANGE_EPS)
    return c, s, -s / rr, c / rr


@njit(cache=True, error_model="numpy")
def planning_information(d0, d1, s, se, a, inv_st2):
    """``(j00, j01, j11)``: the position information RHO plans with for a range/bearing scan from
    the offset ``d`` (UAV to target), docs/model.md §2 and §3.3.

    ``s = |d|^2``, ``se = max(s, min_range^2)``. Outside the range clamp this is the sensor's own
    ``a u u^T + (inv_st2 / r^2) n n^T`` (:func:`information_entries`). Inside it (``s < se``) the
    line of sight is scaled by ``|d| / min_range`` and the clamped bearing information
    ``inv_st2 / se`` stays as an isotropic floor, ``J = (inv_st2 / se) I + (a - inv_st2 / se) d d^T / se``,
    which is finite and smooth up to ``d = 0`` (the planner's clamp, module notes of ``baselines.rho``).
    """
    rho = np.sqrt(se)
    # rho >= min_range; information_entries' own clamp (RANGE_EPS, 1e-6 m) lies below any sane one
    j00, j01, j11 = information_entries(rho, d0 / rho, d1 / rho, a, inv_st2)
    floor = (inv_st2 / se) * ((se - s) / se)
    return j00 + floor, j01, j11 + floor


@njit(cache=True, error_model="numpy")
def planning_information_vjp(d0, d1, s, se, s0, a, inv_st2, jb00, jb01, jb11):
    """``d tr(Jbar J(d)) / d d`` for :func:`planning_information`'s ``J`` and a symmetric ``Jbar``
    (docs/model.md §3.3); returns ``(g0, g1)``.

    ``J = b I + h d d^T`` with ``b = inv_st2 / se``, ``h = (a - b) / se`` (both forms of the clamp),
    so ``tr(Jbar J) = b tr Jbar + h q`` with ``q = d^T Jbar d``; ``se`` moves with ``d`` only
    outside the clamp (``s > s0``, ``s0 = min_range^2``).
    """
    c = inv_st2
    b = c / se
    h = (a - b) / se
    tr = jb00 + jb11
    jd0 = jb00 * d0 + jb01 * d1
    jd1 = jb01 * d0 + jb11 * d1
    q = d0 * jd0 + d1 * jd1
    dg_dse = -(c * tr + a * q) / (se * se) + 2.0 * c * q / (se * se * se) if s > s0 else 0.0
    return 2.0 * (dg_dse * d0 + h * jd0), 2.0 * (dg_dse * d1 + h * jd1)


@njit(cache=True, error_model="numpy")
def _information_flat(r, th, a, inv_st2, out):
    for k in range(r.shape[0]):
        j00, j01, j11 = information_entries(r[k], np.cos(th[k]), np.sin(th[k]), a, inv_st2)
        out[k, 0, 0], out[k, 0, 1], out[k, 1, 0], out[k, 1, 1] = j00, j01, j01, j11


@njit(cache=True, error_model="numpy")
def _jacobian_flat(r, th, out):
    for k in range(r.shape[0]):
        h = jacobian_entries(r[k], np.cos(th[k]), np.sin(th[k]))
        out[k, 0, 0], out[k, 0, 1], out[k, 1, 0], out[k, 1, 1] = h


def position_information(
    r: np.ndarray,
    theta: np.ndarray,
    sigma_r: float,
    sigma_theta: float,
    *,
    sensor: str = "range_bearing",
    params: dict | None = None,
) -> np.ndarray:
    """Per-UAV position information ``H^T R^-1 H`` as ``(..., N, 2, 2)``: the ``information``
    of :data:`SENSOR_TABLE` entry ``sensor`` (``params``: its parameters by name).

    For ``range_bearing``, with ``u = (cos theta, sin theta)`` and ``n = (-sin theta, cos theta)``,
    the Jacobian rows are ``u`` (range) and ``n / r`` (bearing), so
    ``H^T R^-1 H = a u u^T + b n n^T`` with ``a = 1/sigma_r^2``, ``b = 1/(sigma_theta r)^2``.
    """
    entry = SENSOR_TABLE[sensor]  # any entry: the FIM helpers do not need the filter's residual
    r, theta = np.broadcast_arrays(np.asarray(r, dtype=np.float64), np.asarray(theta, dtype=np.float64))
    out = np.empty((r.size, 2, 2))
    flat = (np.ascontiguousarray(r).reshape(-1), np.ascontiguousarray(theta).reshape(-1))
    a, inv_st2 = 1.0 / sigma_r**2, 1.0 / sigma_theta**2
    if entry.code == RANGE_BEARING:
        _information_flat(*flat, a, inv_st2, out)
    else:
        _information_table(
            sensor_functions(), entry.code, entry.param_values(params, "sensor"), *flat, (a, inv_st2), out
        )
    return out.reshape(r.shape + (2, 2))


def jacobian_position(
    r: np.ndarray, theta: np.ndarray, *, sensor: str = "range_bearing", params: dict | None = None
) -> np.ndarray:
    """``d z/d[x_t, y_t]`` as ``(..., N, dim, 2)``: the ``jacobian`` of entry ``sensor``, one row
    per measurement component (for ``range_bearing``, ``d[r, theta]/d[x_t, y_t]``, range clamped
    at RANGE_EPS)."""
    entry = SENSOR_TABLE[sensor]
    r, theta = np.broadcast_arrays(np.asarray(r, dtype=np.float64), np.asarray(theta, dtype=np.float64))
    out = np.empty((r.size, 2, 2))
    flat = (np.ascontiguousarray(r).reshape(-1), np.ascontiguousarray(theta).reshape(-1))
    if entry.code == RANGE_BEARING:
        _jacobian_flat(*flat, out)
    else:
        _jacobian_table(sensor_functions(), entry.code, entry.param_values(params, "sensor"), *flat, out)
    dim = entry.options["dim"]
    return out.reshape(r.shape + (2, 2))[..., :dim, :]  # a one-component entry's second row is zero


@njit(cache=True, error_model="numpy", inline="always")
def measure_one(ctx, z, detected):
    """One env's scans of the target at ``(ctx.tx, ctx.ty)`` by UAVs ``ctx.uav`` ``(N, 2)`` (``ctx``
    a :class:`ScanContext`, its ``noise`` ``(2 N,)`` scratch for the normals), into ``z``,
    ``detected``. The formula :func:`measure` batches.
    """
    key, counter, uav, tx, ty, noise = ctx.key, ctx.counter, ctx.uav, ctx.tx, ctx.ty, ctx.noise
    sigma_r, sigma_theta, max_range, p_detect = ctx.sigma_r, ctx.sigma_theta, ctx.max_range, ctx.p_detect
    n = uav.shape[0]
    _rng.normal_into(key, counter + np.uint64(NOISE_STREAM), noise)
    for k in range(n):
        dx, dy = tx - uav[k, 0], ty - uav[k, 1]
        r = np.sqrt(dx * dx + dy * dy)  # not hypot: its overflow guard is moot at these scales and slow
        z[k, 0] = r + sigma_r * noise[2 * k]
        z[k, 1] = wrap_scalar(np.arctan2(dy, dx) + sigma_theta * noise[2 * k + 1])
        detected[k] = r <= max_range
        if p_detect < 1.0 and not _rng.uniform_one(key, counter + np.uint64(DETECT_STREAM), k) < p_detect:
            detected[k] = False


@njit(cache=True, error_model="numpy")
def measure_component(ctx, component, z, detected):
    """One env's one-component scans into ``z`` ``(N, 1)``: component ``component`` (0 range,
    1 bearing, wrapped) of :func:`measure_one`'s scans of the :class:`ScanContext` ``ctx``, from the
    same draws and detections.

    It runs :func:`measure_one` itself and keeps one column, so a ``bearing_only`` or ``range_only``
    team's scans are the matching column of a ``range_bearing`` team's, bit for bit: passive and
    active runs share their noise (the Box-Muller pairs depend on how many normals are drawn).
    """
    n = ctx.uav.shape[0]
    both, noise = np.empty((n, 2)), np.empty(2 * n)  # the entry's own: the context's scratch holds dim * N = N
    own = ScanContext(
        ctx.key, ctx.counter, ctx.uav, ctx.tx, ctx.ty, ctx.sigma_r, ctx.sigma_theta, ctx.max_range, ctx.p_detect, noise
    )
    measure_one(own, both, detected)
    for k in range(n):
        z[k, 0] = both[k, component]


@njit(cache=True, error_model="numpy")
def field_of_view_one(uav, heading, tx, ty, fov, detected) -> None:
    """Clear ``detected[k]`` where the target at ``(tx, ty)`` lies outside UAV ``k``'s field of view:
    a sector of full angle ``fov`` [rad] about its heading (``uav`` ``(N, 2)``, ``heading`` ``(N,)``).

    The test reads the true line of sight, so a scan's noise never moves it across the edge;
    ``fov >= 2 pi`` sees all round. A sector rather than a gain pattern: an out-of-view target
    gives no scan at all, as with ``max_range`` (docs/model.md §1.3).
    """
    half = 0.5 * fov
    for k in range(uav.shape[0]):
        off = wrap_scalar(np.arctan2(ty - uav[k, 1], tx - uav[k, 0]) - heading[k])
        if abs(off) > half:
            detected[k] = False


def field_of_view(uav_xy: np.ndarray, heading: np.ndarray, target_xy: np.ndarray, *, fov: float, detected: np.ndarray):
    """:func:`field_of_view_one` of every env, in place on ``detected`` ``(B, N)`` (``uav_xy``
    ``(B, N, 2)``, ``heading`` ``(B, N)``, ``target_xy`` ``(B, 2)``); returns ``detected``."""
    if fov >= 2.0 * np.pi:
        return detected
    uav_xy = np.ascontiguousarray(uav_xy, dtype=np.float64)
    heading = np.ascontiguousarray(heading, dtype=np.float64)
    _field_of_view_batch(uav_xy, heading, np.ascontiguousarray(target_xy, dtype=np.float64), float(fov), detected)
    return detected


@njit(cache=True, error_model="numpy")
def _field_of_view_batch(uav_xy, heading, target_xy, fov, detected):
    for b in range(uav_xy.shape[0]):
        field_of_view_one(uav_xy[b], heading[b], target_xy[b, 0], target_xy[b, 1], fov, detected[b])


def measure(
    keys: np.ndarray,
    counter: np.ndarray,
    uav_xy: np.ndarray,
    target_xy: np.ndarray,
    sigma_r: float,
    sigma_theta: float,
    *,
    max_range: float = np.inf,
    p_detect: float = 1.0,
    sensor: str = "range_bearing",
    params: dict | np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Noisy scans of the true target by every UAV: the measurement of :data:`SENSOR_TABLE`
    entry ``sensor`` (``params``: its parameters by name, or its parameter array), or of one
    entry per UAV (``sensor`` a sequence of names; each entry's defaults; :func:`measure_mixed`).

    Returns:
        ``z`` ``(B, N, dim)``, the entry's components (for ``range_bearing`` [range, bearing],
        bearing wrapped; a per-UAV team: each UAV's entry's, NaN past its ``dim``), and ``detected``
        ``(B, N)``: False where the target is beyond ``max_range`` or the scan
        missed (probability ``1 - p_detect``). Undetected rows carry no information
        and must be ignored by the filter.
    """
    B, N = uav_xy.shape[:2]
    envs = (
        np.ascontiguousarray(keys, dtype=np.uint64),
        np.ascontiguousarray(np.broadcast_to(np.asarray(counter, dtype=np.uint64), (B,))),
        np.ascontiguousarray(uav_xy, dtype=np.float64),
        np.ascontiguousarray(target_xy, dtype=np.float64),
    )
    noise_model = (float(sigma_r), float(sigma_theta), float(max_range), float(p_detect))
    names = team_sensors(sensor, N)
    detected = np.empty((B, N), dtype=np.bool_)
    if len(set(names)) > 1:  # one entry per UAV
        if isinstance(params, np.ndarray):
            raise ValueError("sensor: a per-UAV team takes its entries' defaults, not a parameter array")
        z = np.empty((B, N, team_dim(names)))
        values = team_sensor_params(names, params)
        _measure_mixed_table(values, envs, noise_model, z, detected)
        return z, detected
    sensor = names[0]
    entry = SENSOR_TABLE[sensor]
    z = np.empty((B, N, entry.options["dim"]))
    if isinstance(params, np.ndarray):
        values = np.ascontiguousarray(params, dtype=np.float64)
        if values.shape != (len(entry.params),):
            raise ValueError(f"sensor {sensor!r} takes {len(entry.params)} parameters, got an array {values.shape}")
    else:
        values = entry.param_values(params, "sensor")
    _measure_table(SENSOR_TABLE.addresses().addresses, entry.code, values, envs, noise_model, z, detected)
    return z, detected


# -- the sensor table ---------------------------------------------------------------------------
class ScanContext(NamedTuple):
    """What a sensor entry's measurement may read about one env at a step (the record the kernel
    passes): the env's random stream (``key``, ``counter``; draw the noise with
    ``rng.normal_into(key, counter + NOISE_STREAM, noise)`` and detections with
    ``rng.uniform_one(key, counter + DETECT_STREAM, k)``), the UAVs ``uav`` ``(N, 2)``, the true
    target ``(tx, ty)``, the scenario's ``sigma_r``, ``sigma_theta``, ``max_range``, ``p_detect``
    and ``noise``: scratch of ``dim * N`` entries."""

    key: np.uint64
    counter: np.uint64
    uav: np.ndarray
    tx: float
    ty: float
    sigma_r: float
    sigma_theta: float
    max_range: float
    p_detect: float
    noise: np.ndarray


_F1, _F2, _F = types.float64[::1], types.float64[:, ::1], types.float64
#: The record's numba type (field for field :class:`ScanContext`)
SCAN_CONTEXT_TYPE = types.NamedTuple([types.uint64, types.uint64, _F2, _F, _F, _F, _F, _F, _F, _F1], ScanContext)
#: A sensor entry's measurement: ``(ctx, params, z, detected) -> None`` writes one env's scans
#: ``z`` ``(N, dim)`` and ``detected`` ``(N,)`` (False: no information; the filter skips it).
MEASURE_SIGNATURE = types.void(SCAN_CONTEXT_TYPE, _F1, _F2, types.boolean[::1])
#: A sensor entry's information entries: ``(r, c, s, a, inv_st2, params) -> (j00, j01, j11)``, one
#: scan's ``H^T R^-1 H`` in the target position, the target at range ``r`` along the line of sight
#: ``(c, s)`` from the UAV; ``a = 1/sigma_r^2``, ``inv_st2 = 1/sigma_theta^2`` the scenario's noise.
INFORMATION_SIGNATURE = types.UniTuple(_F, 3)(_F, _F, _F, _F, _F, _F1)
#: A sensor entry's Jacobian entries: ``(r, c, s, params) -> (h00, h01, h10, h11)``, the rows
#: ``d z / d (x_t, y_t)`` of its two measurement components.
JACOBIAN_SIGNATURE = types.UniTuple(_F, 4)(_F, _F, _F, _F1)
#: A sensor entry's noise weights: ``(r, a, inv_st2, params) -> (w0, w1)``, the diagonal of
#: ``R^-1`` of one scan at range ``r`` (the filter weighs the innovations with it; it must agree
#: with ``information``: ``H^T diag(w) H``).
WEIGHTS_SIGNATURE = types.UniTuple(_F, 2)(_F, _F, _F, _F1)

#: What RHO plans with (optional): ``(d0, d1, s, se, a, inv_st2, params) -> (j00, j01, j11)``, the
#: position information of a planned scan from the offset ``d`` (UAV to target), ``s = |d|^2``,
#: ``se = max(s, min_range^2)`` (the planner's range clamp): outside the clamp the entry's
#: ``information`` at range ``sqrt(s)`` along ``d / sqrt(s)``, inside it a finite continuation
#: smooth in ``d`` up to ``d = 0`` (range_bearing's: :func:`planning_information`).
PLAN_INFORMATION_SIGNATURE = types.UniTuple(_F, 3)(_F, _F, _F, _F, _F, _F, _F1)
#: Its derivative (optional, given with it): ``(d0, d1, s, se, s0, a, inv_st2, jb00, jb01, jb11,
#: params) -> (g0, g1)``, ``d tr(Jbar J(d)) / d d`` for a symmetric ``Jbar``, ``s0 = min_range^2``
#: (range_bearing's: :func:`planning_information_vjp`).
PLAN_VJP_SIGNATURE = types.UniTuple(_F, 2)(_F, _F, _F, _F, _F, _F, _F, _F, _F, _F, _F1)
#: The compiled functions an entry may leave out (``None``), with their signatures: RHO's pair.
PLANNING_FUNCTIONS = {"plan_information": PLAN_INFORMATION_SIGNATURE, "plan_information_vjp": PLAN_VJP_SIGNATURE}


#: The most measurement components an entry may declare: the Jacobian and weight signatures
#: carry two rows
MAX_DIM = 2
#: The components of ``range_bearing``, the default of an entry that declares none
RANGE_BEARING_COMPONENTS = ("range", "bearing")
#: The codes of the components the filter reads (its residual ``z - h`` by component: a range
#: against the predicted range, a bearing against the predicted bearing, wrapped), and of a row
#: an entry does not have
RANGE_COMPONENT, BEARING_COMPONENT, NO_COMPONENT = 0, 1, -1
COMPONENT_CODES = {"range": RANGE_COMPONENT, "bearing": BEARING_COMPONENT}
#: An entry's component codes as the filter reads them: ``(params) -> (c0, c1)``, the code of
#: each row of ``z`` (:data:`NO_COMPONENT` past ``dim``). Derived by the table from the entry's
#: ``components`` (:func:`component_codes`), never written by hand.
COMPONENTS_SIGNATURE = types.UniTuple(types.int64, 2)(_F1)


# Why the declaration reaches the compiled filter as a function of its own: the filter's record
# (``information_filter.ScanModel``) carries the entry's code and the table's entry points
# (``sensor_functions``), and every World snapshots those column pairs by SENSOR_FUNCTIONS. One
# more column pair, the entry's component codes, lets the residual pick ``z - h`` per row by
# component (range 0, bearing 1) from what the entry declared, with no per-entry branch in the
# filter and no new field in the record (whose type is part of every reward entry's signature).
# One compiled constant per layout the filter reads: a layout is a handful of ints, and numba's
# disk cache needs module-level functions (a closure over the codes would not cache).
def _codes_range_bearing(params):
    return RANGE_COMPONENT, BEARING_COMPONENT


def _codes_range(params):
    return RANGE_COMPONENT, NO_COMPONENT


def _codes_bearing(params):
    return BEARING_COMPONENT, NO_COMPONENT


def _codes_unread(params):
    return NO_COMPONENT, NO_COMPONENT


_COMPONENT_CODE_FUNCTIONS = {
    RANGE_BEARING_COMPONENTS: _codes_range_bearing,
    ("range",): _codes_range,
    ("bearing",): _codes_bearing,
}
_COMPONENT_CODE_FUNCTIONS = {k: njit(COMPONENTS_SIGNATURE, cache=True)(f) for k, f in _COMPONENT_CODE_FUNCTIONS.items()}
_CODES_UNREAD = njit(COMPONENTS_SIGNATURE, cache=True)(_codes_unread)
#: The component layouts the filter flies: its residual, gate and track-management indices are
#: written for these (docs/model.md §1.3, §6); an entry declaring another is refused by a World
FILTER_COMPONENTS = tuple(_COMPONENT_CODE_FUNCTIONS)


def component_codes(components: tuple[str, ...]):
    """The compiled ``component_codes`` function (:data:`COMPONENTS_SIGNATURE`) of an entry with
    measurement ``components``: its rows' codes for a layout of :data:`FILTER_COMPONENTS`, else
    :data:`NO_COMPONENT` for both rows (a layout the filter does not read)."""
    return _COMPONENT_CODE_FUNCTIONS.get(tuple(components), _CODES_UNREAD)


class SensorTable(VariantTable):
    """The :class:`VariantTable` of sensors, whose entries may also give RHO's planning pair
    (:data:`PLANNING_FUNCTIONS`, the table's optional compiled functions): both or neither; and
    whose entries declare their measurement components (``dim``, ``components``)."""

    def register(self, name, kernel=None, *, builtin=False, **options):
        """:meth:`VariantTable.register`, refusing ``plan_information`` without
        ``plan_information_vjp`` or the reverse (``ValueError``; the table compiles them), and
        checking the declared components: ``dim`` in 1..:data:`MAX_DIM`, ``components`` that
        many distinct names (default ``("range", "bearing")``), and ``initiates=False`` for a
        one-component scan (it fixes no point). The entry's ``component_codes`` function is
        derived from ``components`` here (:func:`component_codes`); it is never given."""
        if "component_codes" in options:
            raise ValueError(
                f"sensor variant {name!r}: component_codes is derived from components; declare components instead"
            )
        dim = options.get("dim", self.options["dim"])
        components = options.get("components", self.options["components"])
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or not 1 <= dim <= MAX_DIM:
            raise ValueError(f"sensor variant {name!r}: dim={dim!r} must be 1 or 2 (the rows of its Jacobian)")
        if (
            not isinstance(components, tuple)
            or len(components) != dim
            or len(set(components)) != dim
            or not all(isinstance(c, str) and c for c in components)
        ):
            raise ValueError(
                f"sensor variant {name!r}: components={components!r} must be a tuple of {dim} distinct "
                f"names, one per measurement component (dim={dim})"
            )
        if dim < 2 and options.get("initiates", self.options["initiates"]):
            raise ValueError(f"sensor variant {name!r}: a {dim}-component scan fixes no point; give initiates=False")
        options["dim"] = int(dim)
        options["component_codes"] = component_codes(components)
        given = [k for k in PLANNING_FUNCTIONS if options.get(k) is not None]
        if len(given) == 1:
            (missing,) = set(PLANNING_FUNCTIONS) - set(given)
            raise ValueError(f"sensor variant {name!r} gives {given[0]} without {missing}: RHO needs both")
        return super().register(name, kernel, builtin=builtin, **options)


#: The sensor models: ``Scenario.sensor`` names an entry (docs/contributing.md, "Adding a variant").
SENSOR_TABLE = SensorTable(
    "sensor",
    "sensor",
    MEASURE_SIGNATURE,
    options={"dim": 2, "components": RANGE_BEARING_COMPONENTS, "initiates": True},
    functions={
        "information": INFORMATION_SIGNATURE,
        "jacobian": JACOBIAN_SIGNATURE,
        "weights": WEIGHTS_SIGNATURE,
        "component_codes": COMPONENTS_SIGNATURE,
    },
    optional_functions=PLANNING_FUNCTIONS,
)
as_measure = function_caster(MEASURE_SIGNATURE)
as_information = function_caster(INFORMATION_SIGNATURE)
as_jacobian = function_caster(JACOBIAN_SIGNATURE)
as_weights = function_caster(WEIGHTS_SIGNATURE)
as_plan_information = function_caster(PLAN_INFORMATION_SIGNATURE)
as_plan_information_vjp = function_caster(PLAN_VJP_SIGNATURE)
as_component_codes = function_caster(COMPONENTS_SIGNATURE)
#: The entry the filter inlines (its code): every other entry is called through its address
RANGE_BEARING = 0
#: The code a team's record carries where its UAVs fly different entries (``Scenario.sensor`` a
#: per-UAV tuple): each scan then reads its UAV's row of the table at the head of the team's
#: parameter array (:func:`team_sensor_params`)
MIXED = -1
#: Entries of a UAV's row in a mixed team's parameter array: its entry's code, the slice
#: ``[start, stop)`` of the array that entry reads, its measurement ``dim`` and the two entry
#: points of its measurement (:func:`team_sensor_params`)
UAV_ROW = 6


def _range_bearing_measure(ctx, params, z, detected):
    measure_one(ctx, z, detected)


def _range_bearing_information(r, c, s, a, inv_st2, params):
    return information_entries(r, c, s, a, inv_st2)


def _range_bearing_jacobian(r, c, s, params):
    return jacobian_entries(r, c, s)


def _range_bearing_weights(r, a, inv_st2, params):
    return a, inv_st2


def _range_bearing_plan_information(d0, d1, s, se, a, inv_st2, params):
    return planning_information(d0, d1, s, se, a, inv_st2)


def _range_bearing_plan_information_vjp(d0, d1, s, se, s0, a, inv_st2, jb00, jb01, jb11, params):
    return planning_information_vjp(d0, d1, s, se, s0, a, inv_st2, jb00, jb01, jb11)


SENSOR_TABLE.register(
    "range_bearing",
    _range_bearing_measure,
    doc="range and bearing, noise N(0, diag(sigma_r^2, sigma_theta^2)) (the paper's sensor)",
    builtin=True,
    information=_range_bearing_information,
    jacobian=_range_bearing_jacobian,
    weights=_range_bearing_weights,
    plan_information=_range_bearing_plan_information,
    plan_information_vjp=_range_bearing_plan_information_vjp,
)
assert SENSOR_TABLE["range_bearing"].code == RANGE_BEARING


# -- the one-component sensors (docs/model.md §1.3): range_bearing's rows, one at a time ----------
# Each is range_bearing with one component removed: its measurement is that column of
# range_bearing's scans (measure_component), its information range_bearing's with the other
# weight zero (a = 0: w w^T / (sigma_theta^2 r^2); inv_st2 = 0: u u^T / sigma_r^2), its Jacobian
# and weights the remaining row in row 0 (row 1 zero), and RHO's pair range_bearing's pair with
# that weight zero (exact: both formulas are linear in a and inv_st2).
def _bearing_only_measure(ctx, params, z, detected):
    measure_component(ctx, 1, z, detected)


def _bearing_only_information(r, c, s, a, inv_st2, params):
    return information_entries(r, c, s, 0.0, inv_st2)


def _bearing_only_jacobian(r, c, s, params):
    rr = max(r, RANGE_EPS)
    return -s / rr, c / rr, 0.0, 0.0


def _bearing_only_weights(r, a, inv_st2, params):
    return inv_st2, 0.0


def _bearing_only_plan_information(d0, d1, s, se, a, inv_st2, params):
    return planning_information(d0, d1, s, se, 0.0, inv_st2)


def _bearing_only_plan_information_vjp(d0, d1, s, se, s0, a, inv_st2, jb00, jb01, jb11, params):
    return planning_information_vjp(d0, d1, s, se, s0, 0.0, inv_st2, jb00, jb01, jb11)


def _range_only_measure(ctx, params, z, detected):
    measure_component(ctx, 0, z, detected)


def _range_only_information(r, c, s, a, inv_st2, params):
    return information_entries(r, c, s, a, 0.0)


def _range_only_jacobian(r, c, s, params):
    return c, s, 0.0, 0.0


def _range_only_weights(r, a, inv_st2, params):
    return a, 0.0


def _range_only_plan_information(d0, d1, s, se, a, inv_st2, params):
    return planning_information(d0, d1, s, se, a, 0.0)


def _range_only_plan_information_vjp(d0, d1, s, se, s0, a, inv_st2, jb00, jb01, jb11, params):
    return planning_information_vjp(d0, d1, s, se, s0, a, 0.0, jb00, jb01, jb11)


# registered as a user registers a sensor (docs/contributing.md, "A sensor, step by step")
SENSOR_TABLE.register(
    "bearing_only",
    _bearing_only_measure,
    doc="bearing only (passive), noise N(0, sigma_theta^2); a team initiates by intersecting its bearings, else from the cue",
    builtin=True,
    dim=1,
    components=("bearing",),
    initiates=False,
    information=_bearing_only_information,
    jacobian=_bearing_only_jacobian,
    weights=_bearing_only_weights,
    plan_information=_bearing_only_plan_information,
    plan_information_vjp=_bearing_only_plan_information_vjp,
)
SENSOR_TABLE.register(
    "range_only",
    _range_only_measure,
    doc="range only, noise N(0, sigma_r^2); a track starts from the cue",
    builtin=True,
    dim=1,
    components=("range",),
    initiates=False,
    information=_range_only_information,
    jacobian=_range_only_jacobian,
    weights=_range_only_weights,
    plan_information=_range_only_plan_information,
    plan_information_vjp=_range_only_plan_information_vjp,
)


def filter_refusal(name: str) -> str | None:
    """Why a World cannot fly sensor ``name`` (its components are not one of the layouts
    :data:`FILTER_COMPONENTS`, the scans the filter's residual and track management read), or
    None where it can."""
    entry = SENSOR_TABLE[name]
    components = entry.options["components"]
    if components in FILTER_COMPONENTS:
        return None
    readable = "; ".join(", ".join(c) for c in FILTER_COMPONENTS)
    return (
        f"gives {entry.options['dim']}-component scans ({', '.join(components)}); the filter reads "
        f"scans whose components are one of ({readable}), so no World can fly it; "
        f"{name} is usable for the FIM, geometry and PCRLB helpers (fim.position_fim, "
        f"fim.optimal_geometry, metrics.PCRLB(world, sensor={name!r})) and RHO's planning pair"
    )


def team_sensors(sensor, n_uavs: int) -> tuple[str, ...]:
    """The sensor entry name of each of ``n_uavs`` UAVs: ``sensor`` a name (the whole team's) or
    a sequence of one name per UAV (``Scenario.sensor``); ``ValueError`` naming the field for a
    list of the wrong length or an entry that is not a name."""
    if isinstance(sensor, str):
        return (sensor,) * int(n_uavs)
    names = tuple(sensor)
    if not all(isinstance(s, str) for s in names):
        raise ValueError(f"sensor={sensor!r} must be an entry name or a sequence of one name per UAV")
    if len(names) != n_uavs:
        raise ValueError(f"sensor: {len(names)} entries ({list(names)!r}) for {n_uavs} UAVs: give one per UAV")
    return names


def team_sensor_params(names, params: dict | None = None) -> np.ndarray:
    """The parameter array a team whose UAVs fly the entries ``names`` (one per UAV) reads: one
    entry's values of ``params`` (by name) where every UAV flies it, else the per-UAV table
    followed by each distinct entry's defaults, once each in order of first use. Row ``k`` of the
    table is :data:`UAV_ROW` numbers at ``UAV_ROW * k``: the entry's code, the start and stop of
    its values in this array, its ``dim`` (:func:`uav_row` reads them) and its measurement's two
    entry points (:func:`measure_mixed` calls it through them): integers, exact in a float64
    below 2^53 (checked; user-space addresses are below 2^47).

    Why in the parameter array and not records or arguments of their own: the filter's record
    (``information_filter.ScanModel``) is an argument of the compiled track update, and one more
    array in it cost a fifth of the update (measured: 1.0 -> 1.25 us an env at 4096 envs), and a
    measurement call in the step kernel with arguments the kernel did not pass already cost a
    sixth of the step, though a one-entry team takes neither path. The array is this process's:
    its addresses mean nothing in another. Entries the filter cannot fly are refused
    (:func:`sensor_entry`)."""
    names = tuple(names)
    if len(set(names)) == 1:
        return sensor_entry(names[0]).param_values(params, "sensor")
    if params:
        raise ValueError(f"sensor_params={params!r}: a team of several sensor entries flies each entry's defaults")
    head = np.zeros(UAV_ROW * len(names))
    values, start = [], {}
    offset = len(head)
    measures = SENSOR_TABLE.addresses().addresses
    if not (measures < 2**53).all():
        raise RuntimeError("a measurement entry point is above 2^53: a float64 cannot hold it exactly")
    for k, name in enumerate(names):
        entry = sensor_entry(name)
        if name not in start:
            start[name] = offset
            values.append(entry.param_values(None, "sensor"))
            offset += len(entry.params)
        row = (entry.code, start[name], start[name] + len(entry.params), entry.options["dim"], *measures[entry.code])
        head[UAV_ROW * k : UAV_ROW * (k + 1)] = row
    return np.ascontiguousarray(np.concatenate([head, *values]), dtype=np.float64)


@njit(cache=True, inline="always")
def uav_row(params, k):
    """``(code, start, stop, dim)`` of UAV ``k`` in a mixed team's parameter array
    (:func:`team_sensor_params`)."""
    r = UAV_ROW * k
    return int(params[r]), int(params[r + 1]), int(params[r + 2]), int(params[r + 3])


def team_dim(names) -> int:
    """The width of a team's scans ``z`` ``(..., N, dim)``: the largest ``dim`` of its entries (a UAV
    whose entry has fewer components leaves the rest of its row NaN)."""
    return max(SENSOR_TABLE[name].options["dim"] for name in names)


def sensor_entry(name: str):
    """The table entry ``name`` for the filter, refusing one it cannot fly (:func:`filter_refusal`)."""
    why = filter_refusal(name)
    if why is not None:
        raise ValueError(f"sensor {name!r} {why}")
    return SENSOR_TABLE[name]


def planning_functions(name: str) -> TableSnapshot:
    """Sensor ``name``'s planning pair as RHO's objective calls it: ``addresses`` ``(4,)`` int64,
    the entry points of its ``plan_information`` (0, 1) and ``plan_information_vjp`` (2, 3)
    (read-only), ``keep`` the compiled functions. ``ValueError`` naming the sensor and what it
    lacks where its entry gives no planning pair."""
    entry = SENSOR_TABLE[name]
    if entry.options["plan_information"] is None:
        raise ValueError(
            f"RHO cannot plan with sensor {name!r}: its entry gives no plan_information and "
            "plan_information_vjp (the information of a planned scan and its derivative, which RHO's "
            "objective and gradient need); register them with the sensor "
            "(docs/contributing.md, 'A sensor, step by step')"
        )
    fns = tuple(entry.options[option] for option in PLANNING_FUNCTIONS)
    out = np.array([a for fn, sig in zip(fns, PLANNING_FUNCTIONS.values()) for a in entry_points(fn, sig)])
    out = out.astype(np.int64)
    out.flags.writeable = False  # a wrong address is a crash, not an error
    return TableSnapshot(out, fns)


#: The compiled functions of an entry, in the column pairs of :func:`sensor_functions`
SENSOR_FUNCTIONS = ("information", "jacobian", "weights", "component_codes")


def sensor_functions() -> np.ndarray:
    """``(entries, 8)`` int64, per sensor code the entry points of its ``information`` (columns 0,
    1), ``jacobian`` (2, 3), ``weights`` (4, 5) and ``component_codes`` (6, 7), as
    ``filters.ScanModel.funcs`` takes them
    (read-only). The table's entries hold the compiled functions (a World holds its own
    :meth:`VariantTable.addresses` snapshots as well)."""
    out = np.hstack([SENSOR_TABLE.addresses(f).addresses for f in SENSOR_FUNCTIONS])
    out = np.ascontiguousarray(out)
    out.flags.writeable = False
    return out


@njit(cache=True, error_model="numpy")
def _information_table(funcs, code, params, r, th, weights, out):
    a, inv_st2 = weights  # the scenario's 1/sigma_r^2, 1/sigma_theta^2
    info = as_information(funcs[code, 0], funcs[code, 1])
    for k in range(r.shape[0]):
        j00, j01, j11 = info(r[k], np.cos(th[k]), np.sin(th[k]), a, inv_st2, params)
        out[k, 0, 0], out[k, 0, 1], out[k, 1, 0], out[k, 1, 1] = j00, j01, j01, j11


@njit(cache=True, error_model="numpy")
def _jacobian_table(funcs, code, params, r, th, out):
    jac = as_jacobian(funcs[code, 2], funcs[code, 3])
    for k in range(r.shape[0]):
        out[k, 0, 0], out[k, 0, 1], out[k, 1, 0], out[k, 1, 1] = jac(r[k], np.cos(th[k]), np.sin(th[k]), params)


@njit(cache=True, error_model="numpy")
def measure_mixed(ctx, params, z, detected):
    """One env's scans by a team whose UAVs fly different entries, into ``z`` ``(N, dim)`` (the
    team's widest entry) and ``detected`` ``(N,)``: each distinct entry (the rows of the team's
    parameter array ``params``, :func:`team_sensor_params`, with their measurements' entry
    points) measures the whole team from the same :class:`ScanContext` ``ctx``, and each UAV
    keeps its own entry's row, NaN past that entry's ``dim``.

    Every entry reads the same counter-based draws, so a UAV's scan is the one its entry would
    give it in a team of that entry alone (the built-ins: the matching columns of a
    ``range_bearing`` scan, see :func:`measure_component`). The arguments are a sensor entry's
    (``MEASURE_SIGNATURE``): the step kernel calls it where it would call the entry.
    """
    N = ctx.uav.shape[0]
    buf, det_buf = np.empty(2 * N), np.empty(N, np.bool_)
    for k in range(N):
        code, start, stop, dim = uav_row(params, k)
        seen = False
        for q in range(k):
            seen = seen or uav_row(params, q)[0] == code
        if seen:
            continue
        zk = buf[: N * dim].reshape((N, dim))
        if code == RANGE_BEARING:
            measure_one(ctx, zk, det_buf)
        else:
            r = UAV_ROW * k
            own = as_measure(np.int64(params[r + 4]), np.int64(params[r + 5]))
            own(ctx, params[start:stop], zk, det_buf)
        for q in range(k, N):
            if uav_row(params, q)[0] == code:
                for c in range(z.shape[1]):
                    z[q, c] = zk[q, c] if c < dim else np.nan
                detected[q] = det_buf[q]


@njit(cache=True, error_model="numpy")
def _measure_mixed_table(params, envs, noise_model, z, det):
    keys, counter, uav, target = envs
    sigma_r, sigma_theta, max_range, p_detect = noise_model
    noise = np.empty(2 * z.shape[1])
    for b in range(uav.shape[0]):
        ctx = ScanContext(
            keys[b], counter[b], uav[b], target[b, 0], target[b, 1], sigma_r, sigma_theta, max_range, p_detect, noise
        )
        measure_mixed(ctx, params, z[b], det[b])


@njit(cache=True, error_model="numpy")
def _measure_table(addresses, code, params, envs, noise_model, z, det):
    # envs: (keys, counter, uav, target) of the batch; noise_model: (sigma_r, sigma_theta, max_range, p_detect)
    keys, counter, uav, target = envs
    sigma_r, sigma_theta, max_range, p_detect = noise_model
    noise = np.empty(z.shape[1] * z.shape[2])
    measure = as_measure(addresses[code, 0], addresses[code, 1])
    for b in range(uav.shape[0]):
        ctx = ScanContext(
            keys[b], counter[b], uav[b], target[b, 0], target[b, 1], sigma_r, sigma_theta, max_range, p_detect, noise
        )
        measure(ctx, params, z[b], det[b])
