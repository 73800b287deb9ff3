"""Public Fisher-information helpers (docs/model.md §2); see ``uavtrack_env.models.fim``."""

from .models.fim import (  # noqa: F401
    bearing_only_max_det,
    bearing_separations,
    bearings_from_target,
    det_fim_closed_form,
    geometry_residual,
    information_weights,
    optimal_bearings,
    optimal_geometry,
    position_fim,
    team_max_bearings,
    team_max_det,
)

__all__ = [
    "position_fim",
    "det_fim_closed_form",
    "optimal_bearings",
    "optimal_geometry",
    "bearing_only_max_det",
    "team_max_det",
    "team_max_bearings",
    "information_weights",
    "bearing_separations",
    "bearings_from_target",
    "geometry_residual",
]
