"""The team picture: what a real team shares, batched over the envs of a World.

    picture = TeamPicture.of(world)        # what World.team() returns
    picture.estimate                       # (B, n): the typed way
    picture["estimate"]                    # the same array: the dict-style access older code uses

``B`` is the number of envs, ``N`` the number of UAVs, ``n`` the size of the filter's state
(``world.model.dim``). Scripted policies decide from this picture alone; they never read the truth.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

from .models import filters
from .models.fim import bearing_separations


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

    #: the field names in declaration order (the keys of the old dict); set below the class
    FIELDS: ClassVar[tuple[str, ...]] = ()
    #: the track-status fields (``track_age`` on), docs/model.md §6.6
    TRACK_FIELDS: ClassVar[tuple[str, ...]] = ()

    @classmethod
    def of(cls, world) -> TeamPicture:
        """The picture of every env of ``world`` (copies of its public arrays; docs/model.md §6.6)."""
        ts = world.track_status
        pic = object.__new__(cls)
        # filled without the frozen dataclass's __init__ (one object.__setattr__ a field, ~3 us of a
        # B = 1 decision): this runs every decision of every face, and the fields are exactly these
        pic.__dict__.update(
            uav_states=world.uav_states(),
            estimate=world.x.copy(),
            covariance=world.P.copy(),
            delta=bearing_separations(world.uav_pos, world.estimate_xy),
            time=world.t * world.scenario.dt,
            track_age=ts[:, filters.ST_AGE].copy(),
            steps_since_detection=ts[:, filters.ST_SINCE].copy(),
            gated_scans=ts[:, filters.ST_GATED].copy(),
            track_reinits=ts[:, filters.ST_REINIT].copy(),
            iterated_updates=ts[:, filters.ST_ITERATED].copy(),
            track_consistent=ts[:, filters.ST_INCONSISTENT] == 0,
        )
        return pic

    @classmethod
    def build(cls, uav_states, estimate, covariance, delta, time, **track) -> TeamPicture:
        """A hand-made picture (a test, a planner's prediction); ``track`` sets track-status fields.

        The track-status fields left out are those of a track just started: every counter 0 and
        ``track_consistent`` True, one per env (``B = len(uav_states)``).
        """
        uav_states = np.asarray(uav_states)
        unknown = sorted(set(track) - set(cls.TRACK_FIELDS))
        if unknown:
            raise ValueError(f"unknown track-status field(s) {unknown}; they are {', '.join(cls.TRACK_FIELDS)}")
        B = uav_states.shape[0]
        status = {k: np.zeros(B, dtype=np.int64) for k in cls.TRACK_FIELDS[:-1]}
        status["track_consistent"] = np.ones(B, dtype=bool)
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
        missing = [k for k in names if k not in team]
        if missing:
            raise ValueError(f"team picture lacks {', '.join(map(repr, missing))} (it needs {', '.join(names)})")
        return cls(**{k: team[k] for k in names})

    def take(self, idx) -> TeamPicture:
        """The picture of the envs ``idx`` (an index array or a boolean mask over the B envs)."""
        return type(self)(**{k: np.asarray(getattr(self, k))[idx] for k in self.FIELDS})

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
TeamPicture.TRACK_FIELDS = TeamPicture.FIELDS[TeamPicture.FIELDS.index("track_age") :]
assert TeamPicture.TRACK_FIELDS[-1] == "track_consistent"  # the one flag after the counters

__all__ = ["TeamPicture"]
