"""The team picture: what a real team shares, batched over the envs of a World.

    picture = TeamPicture.of(world)        # what World.team() returns
    picture.estimate                       # (B, n): the typed way
    picture["estimate"]                    # the same array: the dict-style access older code uses

``B`` is the number of envs, ``N`` the number of UAVs, ``n`` the size of the filter's state
(``world.motion_model.dim``). Scripted policies decide from this picture alone; they never read the truth.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, MutableMapping
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np
from numba import njit

from .models import filters
from .models.kinematics import wrap_scalar

# the column of each track-status field in ``World.status_columns`` (the record's declaration order)
_AGE, _SINCE, _GATED, _REINIT, _ITERATED, _INCONSISTENT = (
    filters.TRACK_STATUS.names.index(f) for f in ("age", "since", "gated", "reinit", "iterated", "inconsistent")
)


@njit(cache=True, error_model="numpy")
def _abs_wrapped_differences(phi, out):
    # |wrap(phi_i - phi_j)|: the formula of fim.bearing_separations after its arctan2, with the
    # same compiled wrap its ufunc runs, so every entry is bit-identical (one call, no temporaries)
    B, N = phi.shape
    for b in range(B):
        for i in range(N):
            for j in range(N):
                out[b, i, j] = abs(wrap_scalar(phi[b, i] - phi[b, j]))
    return out


def separations(uav_xy: np.ndarray, est_xy: np.ndarray) -> np.ndarray:
    """``(B, N, N)`` angles ``delta_ij`` in [0, pi] at the estimates ``(B, 2)`` between the UAVs ``(B, N, 2)``.

    The numbers of ``models.fim.bearing_separations`` bit for bit (a test compares them) at a
    fraction of its call overhead: the bearings by numpy's ``arctan2`` on the same C-contiguous
    ``(B, N)`` offsets (numpy's and numba's arctan2 may round differently), the rest compiled.
    """
    phi = np.arctan2(uav_xy[..., 1] - est_xy[:, None, 1], uav_xy[..., 0] - est_xy[:, None, 0])
    B, N = phi.shape
    return _abs_wrapped_differences(phi, np.empty((B, N, N)))


@dataclass(frozen=True, eq=False)
class TeamPicture:
    """The team's own states, the fused target estimate and its track status, per env.

    Attribute access (``picture.uav_states``) is the typed way to read it. For code written
    against the old dict, ``picture["uav_states"]``, ``"uav_states" in picture``, ``keys()``,
    ``items()``, ``get()`` and ``dict(picture)`` work too (an unknown name raises ``KeyError``). The picture is frozen (its
    fields cannot be rebound); derive a changed one with ``dataclasses.replace``. The arrays are
    the picture's own copies, so changing one never changes the World.
    """

    #: ``(B, N, 4)`` float: each UAV's ``[x [m], y [m], heading [rad], speed [m/s]]``
    uav_states: np.ndarray
    #: ``(B, n)`` float: the fused target state estimate, in the order of the filter's
    #: motion model (``model.pos_idx``/``vel_idx`` locate the position [m] and velocity [m/s])
    estimate: np.ndarray
    #: ``(B, n, n)`` float: the covariance of ``estimate`` (units of the states, squared)
    covariance: np.ndarray
    #: ``(B, N, N)`` float: ``delta_ij`` [rad] in [0, pi], the angle at the *estimated* target
    #: between UAVs i and j
    delta: np.ndarray
    #: ``(B,)`` float: time since the episode started [s] (steps times ``dt``)
    time: np.ndarray
    #: ``(B,)`` int: steps since the track started (reset) or was restarted after repeated gating
    track_age: np.ndarray
    #: ``(B,)`` int: steps since the last fused scan (a track started from the cue counts from
    #: before the episode)
    steps_since_detection: np.ndarray
    #: ``(B,)`` int: scans the validation gate refused, this episode
    gated_scans: np.ndarray
    #: ``(B,)`` int: track (re-)initialisations from the scans (converted updates of a wide
    #: prior, and restarts), this episode
    track_reinits: np.ndarray
    #: ``(B,)`` int: steps updated by the iterated EKF, this episode
    iterated_updates: np.ndarray
    #: ``(B,)`` bool: False while the windowed NIS test rejects the track
    track_consistent: np.ndarray
    #: ``(B, N)`` int: steps since each UAV state in ``uav_states`` was sent (0 for the picture's
    #: own UAV, and for every UAV on a perfect network); None in a hand-made picture that leaves it out
    state_age: np.ndarray | None = None

    #: the field names in declaration order (the keys of the old dict); set below the class
    FIELDS: ClassVar[tuple[str, ...]] = ()
    #: the track-status fields (``track_age`` to ``track_consistent``), docs/model.md §6.6
    TRACK_FIELDS: ClassVar[tuple[str, ...]] = ()
    #: the fields a mapping may leave out (``from_mapping``) and ``build`` fills
    OPTIONAL_FIELDS: ClassVar[tuple[str, ...]] = ("state_age",)

    @classmethod
    def of(cls, world, uav: int | None = None) -> TeamPicture:
        """The picture of every env of ``world`` (copies of its public arrays; docs/model.md §6.6).

        ``uav``: UAV ``uav``'s own picture on a network (docs/model.md §8): its filter's estimate
        and track status, the partner states it last received and their age. On a perfect network
        (``world.network`` None) every UAV's picture is the fused one, and ``uav`` changes nothing.
        """
        if uav is not None:
            if isinstance(uav, bool) or not isinstance(uav, (int, np.integer)) or not 0 <= uav < world.n_uavs:
                raise ValueError(f"uav={uav!r} must be an integer in [0, {world.n_uavs - 1}]")
            if world.network is not None:
                return cls._local(world, int(uav))
        pic = object.__new__(cls)
        # filled without the frozen dataclass's __init__ (one object.__setattr__ a field, ~3 us of a
        # B = 1 decision): this runs every decision of every face, and the fields are exactly these
        pic.__dict__.update(
            uav_states=world.uav_states(),
            estimate=world.x.copy(),
            covariance=world.P.copy(),
            delta=separations(world.uav_pos, world.estimate_xy),
            time=world.t * world.scenario.dt,
            # one transposed copy of the status: its rows are the counters (views, not five copies)
            **cls._status(world.status_columns.T.copy()),
            state_age=np.zeros((world.n_envs, world.n_uavs), dtype=np.int64),
        )
        return pic

    @staticmethod
    def _status(ts: np.ndarray) -> dict:
        # the track-status fields from the transposed status columns (one row a counter)
        return dict(
            track_age=ts[_AGE],
            steps_since_detection=ts[_SINCE],
            gated_scans=ts[_GATED],
            track_reinits=ts[_REINIT],
            iterated_updates=ts[_ITERATED],
            track_consistent=ts[_INCONSISTENT] == 0,
        )

    @classmethod
    def _local(cls, world, i: int) -> TeamPicture:
        # UAV i's picture on a network: its current filter and what it holds of its partners
        net = world.network
        known = net.known[:, i].copy()
        est = net.x[:, i, 0].copy()
        m = world.motion_model
        return cls(
            uav_states=known,
            estimate=est,
            covariance=net.P[:, i, 0].copy(),
            delta=separations(np.ascontiguousarray(known[..., :2]), np.ascontiguousarray(est[:, :: m.order])),
            time=world.t * world.scenario.dt,
            **cls._status(filters.status_columns(np.ascontiguousarray(net.status[:, i, 0])).T.copy()),
            state_age=world.t[:, None] - net.known_t[:, i],
        )

    @classmethod
    def build(cls, uav_states, estimate, covariance, delta, time, **track) -> TeamPicture:
        """A hand-made picture (a test, a planner's prediction); ``track`` sets track-status fields.

        The track-status fields left out are those of a track just started: every counter 0 and
        ``track_consistent`` True, one per env (``B = len(uav_states)``).
        """
        uav_states = np.asarray(uav_states)
        unknown = sorted(set(track) - set(cls.TRACK_FIELDS) - set(cls.OPTIONAL_FIELDS))
        if unknown:
            raise ValueError(f"unknown track-status field(s) {unknown}; they are {', '.join(cls.TRACK_FIELDS)}")
        B = uav_states.shape[0]
        status = {k: np.zeros(B, dtype=np.int64) for k in cls.TRACK_FIELDS[:-1]}
        status["track_consistent"] = np.ones(B, dtype=bool)
        status["state_age"] = np.zeros(uav_states.shape[:2], dtype=np.int64)
        status.update(track)
        return cls(
            uav_states, np.asarray(estimate), np.asarray(covariance), np.asarray(delta), np.asarray(time), **status
        )

    @classmethod
    def from_mapping(cls, team: Mapping) -> TeamPicture:
        """A picture from a dict with the field names as keys (the old ``World.team()`` dict).

        A ``TeamPicture`` is returned as it is; a mapping that lacks a field raises ``ValueError``
        naming it (extra keys are ignored).
        """
        if isinstance(team, cls):
            return team
        if not hasattr(team, "keys"):
            raise ValueError(f"a team picture must be a TeamPicture or a mapping, got {type(team).__name__}")
        names = cls.FIELDS
        missing = [k for k in names if k not in team and k not in cls.OPTIONAL_FIELDS]
        if missing:
            raise ValueError(f"team picture lacks {', '.join(map(repr, missing))} (it needs {', '.join(names)})")
        return cls(**{k: team[k] for k in names if k in team})

    def take(self, idx) -> TeamPicture:
        """The picture of the envs ``idx`` (an index array or a boolean mask over the B envs)."""
        return type(self)(**{k: np.asarray(v)[idx] for k, v in self.items() if v is not None})

    def env(self, b: int) -> dict:
        """Env ``b``'s picture as a plain dict of unbatched arrays (what the PettingZoo infos carry)."""
        return {k: getattr(self, k)[b] for k in self.FIELDS}

    # -- the dict-style access of the old picture ------------------------------------
    def __getitem__(self, key: str):
        if not isinstance(key, str) or key not in self.FIELDS:
            raise KeyError(key)
        return getattr(self, key)

    def __contains__(self, key) -> bool:
        return isinstance(key, str) and key in self.FIELDS

    def keys(self) -> tuple[str, ...]:
        """The field names (so ``dict(picture)`` and ``for k in picture.keys()`` work as on the dict)."""
        return self.FIELDS

    def items(self) -> list[tuple[str, np.ndarray]]:
        """``(name, array)`` per field, as the dict's ``items()`` gave them."""
        return [(k, getattr(self, k)) for k in self.FIELDS]

    def get(self, key: str, default=None):
        """The field ``key``, or ``default`` for a name that is not a field (as ``dict.get``)."""
        return getattr(self, key) if key in self else default

    def __iter__(self) -> Iterator[str]:
        return iter(self.FIELDS)


TeamPicture.FIELDS = tuple(f.name for f in fields(TeamPicture))
TeamPicture.TRACK_FIELDS = TeamPicture.FIELDS[
    TeamPicture.FIELDS.index("track_age") : TeamPicture.FIELDS.index("track_consistent") + 1
]


@njit(cache=True)
def _pack_env(b, uav_pos, heading, speed, x, P, status, t, f, i):
    # env b's rows, copied bit for bit: f = [uav_states (N, 4), estimate (n), covariance (n, n)],
    # i = [status row, t]
    N, n = heading.shape[1], x.shape[1]
    k = 0
    for u in range(N):
        f[k], f[k + 1], f[k + 2], f[k + 3] = uav_pos[b, u, 0], uav_pos[b, u, 1], heading[b, u], speed[b, u]
        k += 4
    for q in range(n):
        f[k + q] = x[b, q]
    k += n
    for q in range(n):
        for r in range(n):
            f[k + q * n + r] = P[b, q, r]
    for q in range(status.shape[1]):
        i[q] = status[b, q]
    i[status.shape[1]] = t[b]


class TeamInfo(MutableMapping):
    """Env ``b``'s team picture as the PettingZoo infos carry it: field name -> unbatched array,
    the dict ``TeamPicture.of(world).env(b)`` gives, built only when first read.

    Why lazy, and why this way: a step's infos are often never read (a learner reads the
    observations), yet building the dict (a dozen arrays, and ``delta``'s trigonometry) cost
    more than the step's simulation. :meth:`of` copies env ``b``'s rows into two small
    buffers of its own, in one compiled call, at the moment the env hands the info out; the
    arrays are made from those buffers on the first read (the first key access, iteration,
    ``len``, comparison or copy). The World stepping on never changes an info already handed
    out, whether or not it was read, because nothing in it points into the World.

    Every value is the one ``TeamPicture.of(world).env(b)`` gives at that step, bit for bit and
    of the same type (``uav_states``, ``estimate``, ``covariance`` and ``delta`` arrays; ``time``
    a ``numpy.float64``; the counters ``numpy.int64``; ``track_consistent`` a ``numpy.bool_``).
    It behaves as the plain dict did (keys in ``TeamPicture.FIELDS`` order, ``[]``, ``get``,
    ``items``, ``dict(info)``, assignment), except that it is not a ``dict`` instance, and
    ``==`` compares the arrays (exactly) and gives a bool, as
    ``gymnasium.utils.env_checker.data_equivalence`` (PettingZoo's seed test) needs of a
    mapping that is not a dict.
    """

    __slots__ = ("_f", "_i", "_n_uavs", "_dim", "_order", "_dt", "_data")

    def __init__(self, f: np.ndarray, i: np.ndarray, n_uavs: int, dim: int, order: int, dt: float):
        # f, i: the buffers of _pack_env; dim: the filter's state size n; order: states per axis
        self._f, self._i, self._n_uavs, self._dim, self._order, self._dt = f, i, n_uavs, dim, order, dt
        self._data: dict | None = None

    @classmethod
    def of(cls, world, b: int = 0, uav: int | None = None) -> TeamInfo:
        """Env ``b``'s picture of ``world`` now (copied at once; its arrays are made when first read).

        ``uav``: UAV ``uav``'s own picture on a network (``TeamPicture.of(world, uav).env(b)``,
        built at once); on a perfect network every UAV's picture is the fused one.
        """
        if uav is not None and world.network is not None:
            info = cls(None, None, world.n_uavs, world.x.shape[1], world.motion_model.order, world.scenario.dt)
            info._data = TeamPicture.of(world, uav).take([b]).env(0)
            return info
        N, n = world.n_uavs, world.x.shape[1]
        f = np.empty(4 * N + n + n * n)
        status = world.status_columns
        i = np.empty(status.shape[1] + 1, dtype=np.int64)
        _pack_env(b, world.uav_pos, world.uav_heading, world.uav_speed, world.x, world.P, status, world.t, f, i)
        return cls(f, i, N, n, world.motion_model.order, world.scenario.dt)

    def _fields(self) -> dict:
        d = self._data
        if d is None:
            N, n, f, st = self._n_uavs, self._dim, self._f, self._i
            uav = f[: 4 * N].reshape(N, 4)
            est = f[4 * N : 4 * N + n]
            # the same formulas as TeamPicture.of on a batch of one, so the same bits
            d = self._data = {
                "uav_states": uav,
                "estimate": est,
                "covariance": f[4 * N + n :].reshape(n, n),
                "delta": separations(uav[None, :, :2], est[None, :: self._order])[0],
                "time": (st[-1:] * self._dt)[0],
                "track_age": st[_AGE],
                "steps_since_detection": st[_SINCE],
                "gated_scans": st[_GATED],
                "track_reinits": st[_REINIT],
                "iterated_updates": st[_ITERATED],
                "track_consistent": st[_INCONSISTENT] == 0,
                "state_age": np.zeros(N, dtype=np.int64),
            }
        return d

    def __getitem__(self, key: str):
        return self._fields()[key]

    def __setitem__(self, key: str, value) -> None:
        self._fields()[key] = value

    def __delitem__(self, key: str) -> None:
        del self._fields()[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._fields())

    def __len__(self) -> int:
        return len(self._fields())

    def __eq__(self, other) -> bool:
        if not isinstance(other, Mapping):
            return NotImplemented
        mine = self._fields()
        if mine.keys() != set(other.keys()):  # in any order, as dicts compare
            return False
        return all(np.array_equal(v, other[k]) for k, v in mine.items())

    __hash__ = None  # mutable, like the dict it stands for

    def __repr__(self) -> str:
        return f"TeamInfo({self._fields()!r})"


__all__ = ["TeamInfo", "TeamPicture", "separations"]
