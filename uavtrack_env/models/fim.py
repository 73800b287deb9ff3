"""Fisher information of a UAV team's scans and its optimal geometry (docs/model.md §2).

The instantaneous position FIM of N UAVs is ``J_N = sum_i H_i^T R^-1 H_i``. With
``a = 1/sigma_r^2`` and ``b_i = 1/(sigma_theta r_i)^2``, for range/bearing scans:

    det J_N = N a sum_i b_i + sum_{i<j} (a - b_i)(a - b_j) sin^2(delta_ij)

where ``delta_ij`` is the angle at the target between UAVs i and j. Far from the
target ``b_i << a`` and the ``sin^2`` terms dominate, so spreading the bearings
(triangulation) pays more than closing the range.

Every helper takes the sensor (an entry of ``sensors.SENSOR_TABLE``, or one per UAV): the
built-in ``bearing_only`` and ``range_only`` drop one of the two terms (``a = 0`` or ``b_i = 0``
per UAV, :func:`det_fim_closed_form`); at equal ranges all three share the optimal placements
(:func:`optimal_bearings`); the largest det over the bearings at any ranges, mixed teams included,
is :func:`team_max_det` (reached at :func:`team_max_bearings`), and :func:`optimal_geometry` finds
the optimum numerically where no closed form holds (user entries).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numba import njit
from numpy.typing import ArrayLike

from .kinematics import wrap_angle
from .sensors import position_information, range_bearing

#: The entries whose information is ``a_i u u^T + b_i w w^T`` with the scenario's ``a`` and
#: ``b_i = 1/(sigma_theta r_i)^2`` or zero (docs/model.md §2): which of the two terms each keeps.
#: The closed forms (:func:`det_fim_closed_form`, :func:`optimal_bearings`) hold for these.
CLOSED_FORM_SENSORS = {"range_bearing": (True, True), "bearing_only": (False, True), "range_only": (True, False)}


def _as_xy(uav_xy, target_xy):
    uav_xy = np.asarray(uav_xy, dtype=np.float64)
    target_xy = np.asarray(target_xy, dtype=np.float64)
    if uav_xy.ndim < 2 or uav_xy.shape[-1] != 2:
        raise ValueError(f"uav_xy must have shape (..., N, 2), got {uav_xy.shape}")
    if target_xy.shape[-1:] != (2,):
        raise ValueError(f"target_xy must have shape (..., 2), got {target_xy.shape}")
    return uav_xy, target_xy


def _per_uav(sensor, params, n: int) -> tuple[tuple[str, ...], tuple]:
    """``(sensors, params)`` one per UAV: a name (and its params dict) for the team, or sequences of ``n``."""
    if isinstance(sensor, str):
        return (sensor,) * n, (params,) * n
    if not isinstance(sensor, Sequence) or not all(isinstance(s, str) for s in sensor):
        raise ValueError(f"sensor={sensor!r} must be an entry name or a sequence of one name per UAV")
    if len(sensor) != n:
        raise ValueError(f"sensor: {len(sensor)} entries for {n} UAVs ({list(sensor)!r})")
    if params is None:
        params = (None,) * n
    elif isinstance(params, Mapping) or len(params) != n:
        raise ValueError(f"params: per-UAV sensors take one dict (or None) per UAV, got {params!r}")
    return tuple(sensor), tuple(params)


def position_fim(
    uav_xy: ArrayLike,
    target_xy: ArrayLike,
    sigma_r: float = 10.0,
    sigma_theta: float = np.deg2rad(0.1),
    *,
    sensor: str | Sequence[str] = "range_bearing",
    params: dict | Sequence[dict | None] | None = None,
) -> np.ndarray:
    """Position Fisher information ``(..., 2, 2)`` of UAVs ``(..., N, 2)`` on a target ``(..., 2)``:
    the sum of each scan's information from ``sensors.SENSOR_TABLE`` entry ``sensor`` (its FIM
    contribution; ``params`` its parameters by name), or per UAV from ``sensor`` a sequence of
    ``N`` names (``params`` then one dict or None per UAV)."""
    uav_xy, target_xy = _as_xy(uav_xy, target_xy)
    r, th = range_bearing(uav_xy, target_xy)
    if isinstance(sensor, str):
        return position_information(r, th, sigma_r, sigma_theta, sensor=sensor, params=params).sum(axis=-3)
    names, plist = _per_uav(sensor, params, r.shape[-1])
    parts = [
        position_information(r[..., i], th[..., i], sigma_r, sigma_theta, sensor=s, params=p)
        for i, (s, p) in enumerate(zip(names, plist))
    ]
    return np.sum(parts, axis=0)


def information_weights(
    r: ArrayLike, sigma_r: float = 10.0, sigma_theta: float = np.deg2rad(0.1), *, sensor="range_bearing"
) -> tuple[np.ndarray, np.ndarray]:
    """``(a_i, b_i)``, each ``(..., N)``: the range and bearing weights of docs/model.md §2,
    ``J_i = a_i u u^T + b_i w w^T``, of UAVs at ranges ``r`` carrying ``sensor`` (a closed-form
    entry of :data:`CLOSED_FORM_SENSORS`, or one per UAV): ``a_i = 1/sigma_r^2`` or 0, ``b_i =
    1/(sigma_theta r_i)^2`` or 0. ``ValueError`` for an entry without the closed form."""
    r = np.asarray(r, dtype=np.float64)
    names, _ = _per_uav(sensor, None, r.shape[-1])
    unknown = sorted({s for s in names if s not in CLOSED_FORM_SENSORS})
    if unknown:
        raise ValueError(
            f"sensor {unknown[0]!r} has no closed form here (the closed forms cover {sorted(CLOSED_FORM_SENSORS)}); "
            "use position_fim and optimal_geometry"
        )
    keep_a = np.array([CLOSED_FORM_SENSORS[s][0] for s in names])
    keep_b = np.array([CLOSED_FORM_SENSORS[s][1] for s in names])
    a = np.where(keep_a, 1.0 / sigma_r**2, 0.0) * np.ones_like(r)
    b = np.where(keep_b, 1.0 / (sigma_theta * r) ** 2, 0.0)
    return a, b


def _bearing_from_target(ux, uy, tx, ty):
    # written once for numpy arrays and, compiled, for the kernels' scalars; numpy's and
    # numba's arctan2 may round differently, so each path keeps its own numbers
    return np.arctan2(uy - ty, ux - tx)


#: Scalar form for compiled kernels: ``bearing_from_target_scalar(ux, uy, tx, ty)`` is the
#: bearing of a UAV at ``(ux, uy)`` seen from a target at ``(tx, ty)``, in (-pi, pi].
bearing_from_target_scalar = njit(cache=True, error_model="numpy")(_bearing_from_target)


def bearings_from_target(uav_xy: ArrayLike, target_xy: ArrayLike) -> np.ndarray:
    """Bearing ``phi_i`` of each UAV seen from the target, ``(..., N)`` in (-pi, pi]."""
    uav_xy, target_xy = _as_xy(uav_xy, target_xy)
    return _bearing_from_target(uav_xy[..., 0], uav_xy[..., 1], target_xy[..., None, 0], target_xy[..., None, 1])


def bearing_separations(uav_xy: ArrayLike, target_xy: ArrayLike) -> np.ndarray:
    """Angles ``delta_ij`` in [0, pi] at the target between UAVs i and j, ``(..., N, N)``."""
    phi = bearings_from_target(uav_xy, target_xy)
    return np.abs(wrap_angle(phi[..., :, None] - phi[..., None, :]))


def det_fim_closed_form(
    uav_xy: ArrayLike,
    target_xy: ArrayLike,
    sigma_r: float = 10.0,
    sigma_theta: float = np.deg2rad(0.1),
    *,
    sensor: str | Sequence[str] = "range_bearing",
) -> np.ndarray:
    """``det J_N`` by the closed form of docs/model.md §2 (``(...)``), for ``sensor`` a closed-form
    entry (:data:`CLOSED_FORM_SENSORS`) or one per UAV: with per-UAV weights ``(a_i, b_i)``
    (:func:`information_weights`),
    ``det J_N = sum_i a_i b_i + sum_{i<j} [a_i b_j + a_j b_i + (a_i - b_i)(a_j - b_j) sin^2 delta_ij]``
    (bearing only: ``sum_{i<j} b_i b_j sin^2 delta_ij``; range only: ``a^2 sum_{i<j} sin^2 delta_ij``)."""
    uav_xy, target_xy = _as_xy(uav_xy, target_xy)
    r, _ = range_bearing(uav_xy, target_xy)
    if sensor != "range_bearing":
        a, b = information_weights(r, sigma_r, sigma_theta, sensor=sensor)
        sin2 = np.sin(bearing_separations(uav_xy, target_xy)) ** 2
        ai, aj, bi, bj = a[..., :, None], a[..., None, :], b[..., :, None], b[..., None, :]
        pair = ai * bj + aj * bi + (ai - bi) * (aj - bj) * sin2
        iu = np.triu_indices(r.shape[-1], 1)
        return (a * b).sum(axis=-1) + pair[..., iu[0], iu[1]].sum(axis=-1)
    # range_bearing: the shared-a form, as it always was computed
    n = r.shape[-1]
    a = 1.0 / sigma_r**2
    b = 1.0 / (sigma_theta * r) ** 2
    sin2 = np.sin(bearing_separations(uav_xy, target_xy)) ** 2
    pair = (a - b)[..., :, None] * (a - b)[..., None, :] * sin2
    return n * a * b.sum(axis=-1) + 0.5 * pair.sum(axis=(-1, -2))


def geometry_residual(phi: ArrayLike) -> np.ndarray:
    """``|sum_i exp(2j phi_i)| / N`` in [0, 1]: zero exactly at the equal-range optima.

    ``sum_{i<j} sin^2(phi_i - phi_j) = (N^2 - |sum_i e^{2j phi_i}|^2) / 4``.
    """
    phi = np.asarray(phi, dtype=np.float64)
    return np.abs(np.exp(2j * phi).sum(axis=-1)) / phi.shape[-1]


def optimal_bearings(n: int, layout: str = "fan", center: float = 0.0, *, sensor: str = "range_bearing") -> np.ndarray:
    """Bearings (from the target) of an optimal placement of ``n`` UAVs at equal range.

    ``"fan"``: ``phi_i = center + (i - (n-1)/2) pi / n``, optimal for any n >= 1
    (n = 2: 90 deg apart; n = 3: 60/120 deg). ``"paired"`` (even n >= 4): the fan of
    n/2 slots with each slot taken twice, UAV i in slot ``i mod n/2``; for n = 4 this is
    the paper's two pairs 90 deg apart (delta_13 = delta_24 = 0).

    ``sensor``: every entry of :data:`CLOSED_FORM_SENSORS` has these optima (docs/model.md §2: at
    equal ranges ``det J_N`` is ``N^2 a b + (a - b)^2 S``, ``b^2 S`` or ``a^2 S`` with
    ``S = sum_{i<j} sin^2 delta_ij``, all largest where ``sum_i e^{2j phi_i} = 0``); another entry
    is refused (:func:`optimal_geometry` finds its optimum numerically).
    """
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if sensor not in CLOSED_FORM_SENSORS:
        raise ValueError(
            f"sensor {sensor!r} has no closed-form optimum here (those cover {sorted(CLOSED_FORM_SENSORS)}); "
            "use optimal_geometry"
        )
    if layout == "fan":
        return wrap_angle(center + (np.arange(n) - (n - 1) / 2.0) * np.pi / n)
    if layout == "paired":
        if n < 4 or n % 2:
            raise ValueError(f"layout 'paired' needs an even n >= 4, got n={n}")
        half = optimal_bearings(n // 2, "fan", center, sensor=sensor)
        return half[np.arange(n) % (n // 2)]
    raise ValueError(f"unknown layout {layout!r}; use 'fan' or 'paired'")


def _team_ranges(ranges) -> np.ndarray:
    # the ranges (..., N) the closed-form maxima take, refused unless positive and finite
    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim < 1 or r.shape[-1] < 1 or not (np.isfinite(r) & (r > 0)).all():
        raise ValueError(f"ranges must be positive finite ranges, shape (..., N); got {ranges!r}")
    return r


def bearing_only_max_det(ranges: ArrayLike, sigma_theta: float = np.deg2rad(0.1)) -> np.ndarray:
    """The largest ``det J_N`` of bearing-only UAVs at ``ranges`` ``(..., N)`` over their bearings
    (docs/model.md §2), ``(...)``.

    With ``b_i = 1/(sigma_theta r_i)^2``, ``B = sum_i b_i`` and ``b_max`` the largest,
    ``det J_N = sum_{i<j} b_i b_j sin^2 delta_ij = (B^2 - |sum_i b_i e^{2j phi_i}|^2) / 4``, so the
    maximum is ``B^2 / 4`` where the doubled bearings weighted by ``b_i`` can close a polygon
    (``b_max <= B / 2``), else ``b_max (B - b_max)``: every other UAV 90 deg from the nearest one.
    At equal ranges this is ``N^2 b^2 / 4``, the fan's."""
    r = _team_ranges(ranges)
    b = 1.0 / (sigma_theta * r) ** 2
    total, top = b.sum(axis=-1), b.max(axis=-1)
    return np.where(top <= 0.5 * total, 0.25 * total**2, top * (total - top))


def _team_weights(ranges, sigma_r, sigma_theta, sensor):
    # (|c_i|, sign c_i < 0, A + B) of the closed-form entries at ranges (..., N), c_i = a_i - b_i
    r = _team_ranges(ranges)
    a, b = information_weights(r, sigma_r, sigma_theta, sensor=sensor)
    c = a - b
    return np.abs(c), c < 0, (a + b).sum(axis=-1)


def team_max_det(
    ranges: ArrayLike,
    sigma_r: float = 10.0,
    sigma_theta: float = np.deg2rad(0.1),
    *,
    sensor: str | Sequence[str] = "range_bearing",
) -> np.ndarray:
    """The largest ``det J_N`` over the bearings of UAVs at ``ranges`` ``(..., N)`` carrying
    ``sensor`` (a closed-form entry of :data:`CLOSED_FORM_SENSORS`, or one per UAV: a mixed team),
    ``(...)`` (docs/model.md §2).

    Each scan adds ``a_i u uᵀ + b_i n nᵀ`` (:func:`information_weights`). Writing ``u uᵀ`` and
    ``n nᵀ`` as ``(I ± R(2 theta))/2``, with ``R`` the reflection of doubled angle, gives
    ``det J_N = ((A + B)^2 - |sum_i c_i e^{2j phi_i}|^2) / 4`` where ``A``, ``B`` sum the weights
    and ``c_i = a_i - b_i``. The bearings choose only the directions of the ``|c_i|``-long
    vectors, so the shortest resultant is 0 where they can close a polygon (the longest at most
    half their sum) and else the longest less all the others: the maximum is ``(A + B)^2 / 4``,
    or ``((A + B)^2 - (2 max|c_i| - sum|c_i|)^2) / 4``. Bearing only is
    :func:`bearing_only_max_det`; :func:`team_max_bearings` gives bearings that reach it.
    ``ValueError`` for an entry without the closed form (use :func:`optimal_geometry`)."""
    w, _, total = _team_weights(ranges, sigma_r, sigma_theta, sensor)
    short = np.maximum(2.0 * w.max(axis=-1) - w.sum(axis=-1), 0.0)
    return 0.25 * (total**2 - short**2)


def team_max_bearings(
    ranges: ArrayLike,
    sigma_r: float = 10.0,
    sigma_theta: float = np.deg2rad(0.1),
    *,
    sensor: str | Sequence[str] = "range_bearing",
) -> np.ndarray:
    """Bearings ``(..., N)`` (from the target, in (-pi, pi]) at which UAVs at ``ranges`` carrying
    ``sensor`` reach :func:`team_max_det` (docs/model.md §2).

    The maximisers are a family (a common rotation, mirroring a UAV through the target, and,
    where the ``|c_i|`` close a polygon with room to spare, a continuum of polygons); this is one
    of them. Where they cannot close, the strongest UAV's doubled bearing points one way and every
    other's the opposite way. Where they can, the UAVs sorted by ``|c_i|`` (largest first) form
    three groups, the longest prefix whose weights sum to at most half the total, the next UAV,
    and the rest, and each group shares one doubled bearing: the triangle of the three group sums
    (none above half the total). A UAV with ``c_i < 0`` (its bearing information the larger)
    turns its doubled bearing by pi, i.e. its bearing by 90 deg. At equal ranges and N = 2, 3 this
    is the 90 deg pair and the fan; for N = 4 the paired layout."""
    w, negative, _ = _team_weights(ranges, sigma_r, sigma_theta, sensor)
    order = np.argsort(-w, axis=-1, kind="stable")
    ws = np.take_along_axis(w, order, axis=-1)
    total = ws.sum(axis=-1, keepdims=True)
    prefix = np.cumsum(ws, axis=-1)
    k = np.minimum((prefix <= 0.5 * total * (1 + 1e-12)).sum(axis=-1, keepdims=True), ws.shape[-1] - 1)
    k = np.maximum(k, 1)  # the strongest UAV leads the first group whatever the rounding
    l1 = np.take_along_axis(prefix, k - 1, axis=-1)
    l2 = np.take_along_axis(ws, k, axis=-1) if ws.shape[-1] > 1 else np.zeros_like(l1)
    l3 = total - l1 - l2
    closes = 2.0 * ws[..., :1] <= total
    with np.errstate(invalid="ignore", divide="ignore"):
        cos2 = np.clip((l3**2 - l1**2 - l2**2) / (2.0 * l1 * l2), -1.0, 1.0)
    th2 = np.where(closes & (l2 > 0), np.arccos(np.nan_to_num(cos2, nan=-1.0)), np.pi)
    th3 = np.angle(-(l1 + l2 * np.exp(1j * th2)))
    th3 = np.where(closes, th3, np.pi)
    idx = np.arange(ws.shape[-1])
    alpha_sorted = np.where(idx < k, 0.0, np.where(idx == k, th2, th3))
    alpha = np.empty_like(alpha_sorted)
    np.put_along_axis(alpha, order, alpha_sorted, axis=-1)
    return wrap_angle(0.5 * (alpha + np.where(negative, np.pi, 0.0)))


def _bearing_logdet(phi, r, sigma_r, sigma_theta, names, plist, h):
    """``log det J_N`` of UAVs at ranges ``r`` and bearings ``phi`` (from the target), and its
    gradient in ``phi`` (each UAV's information differentiated by central differences of step ``h``)."""
    n = len(phi)
    # the line of sight from UAV i to the target is the bearing from the target plus pi; phi - h,
    # phi and phi + h in one call per UAV
    th = np.stack([phi - h, phi, phi + h]) + np.pi
    J = np.stack(
        [
            position_information(np.full(3, r[i]), th[:, i], sigma_r, sigma_theta, sensor=s, params=p)
            for i, (s, p) in enumerate(zip(names, plist))
        ]
    )  # (N, 3, 2, 2)
    total = J[:, 1].sum(axis=0)
    sign, logdet = np.linalg.slogdet(total)
    # a rank-deficient J (one range-only UAV, collinear bearing-only ones) rounds to a det of
    # ~1e-16 of its trace squared: singular, not a placement that fixes the position
    if sign <= 0 or np.exp(logdet) <= 1e-13 * np.trace(total) ** 2:
        return -np.inf, np.zeros(n)
    inv = np.linalg.inv(total)
    dJ = (J[:, 2] - J[:, 0]) / (2.0 * h)
    return logdet, np.einsum("ij,nji->n", inv, dJ)


def optimal_geometry(
    ranges: ArrayLike,
    sigma_r: float = 10.0,
    sigma_theta: float = np.deg2rad(0.1),
    *,
    sensor: str | Sequence[str] = "range_bearing",
    params: dict | Sequence[dict | None] | None = None,
    starts: int = 24,
    seed: int = 0,
) -> tuple[np.ndarray, float]:
    """Bearings ``phi`` ``(N,)`` (seen from the target, in (-pi, pi]) of UAVs at the fixed
    ``ranges`` ``(N,)`` that maximise ``log det J_N`` (docs/model.md §2), and that maximum, found
    numerically: BFGS from ``starts`` random starts drawn with ``seed`` (no closed form is
    assumed), the gradient from central differences of each UAV's information.

    ``sensor``: any entry of ``sensors.SENSOR_TABLE``, or one per UAV (``params`` as
    :func:`position_fim` takes them). For the closed-form entries at equal ranges the fan is
    optimal already; this is for what has no closed form (the bearings at unequal ranges, mixed
    sensors, user entries; for the closed-form entries the *maximum* at any ranges is
    :func:`team_max_det`, :func:`bearing_only_max_det` for a bearing-only team). The optimum is a set (a common rotation, and mirroring a UAV through the target,
    keep ``det J_N``): compare separations, or ``det``. ``log det`` is ``-inf`` where no
    placement fixes the position (one range-only UAV).
    """
    from scipy.optimize import minimize

    r = np.asarray(ranges, dtype=np.float64)
    if r.ndim != 1 or len(r) < 1 or not (np.isfinite(r) & (r > 0)).all():
        raise ValueError(f"ranges={ranges!r} must be a non-empty sequence of positive finite ranges")
    n = len(r)
    names, plist = _per_uav(sensor, params, n)
    if not isinstance(starts, (int, np.integer)) or starts < 1:
        raise ValueError(f"starts={starts!r} must be a positive integer")
    h = 1e-6  # rad: the information is smooth in the bearing; central differences err ~h^2

    def f(phi):
        v, g = _bearing_logdet(phi, r, sigma_r, sigma_theta, names, plist, h)
        return (np.inf, g) if not np.isfinite(v) else (-v, -g)

    g = np.random.default_rng(seed)
    best_phi, best = np.zeros(n), np.inf
    for _ in range(starts):
        x0 = g.uniform(-np.pi, np.pi, n)
        res = minimize(f, x0, jac=True, method="BFGS", options={"gtol": 1e-10, "maxiter": 500})
        if np.isfinite(res.fun) and res.fun < best:
            best_phi, best = res.x, res.fun
    return wrap_angle(best_phi), float(-best)
