"""The filter and its track management, by their public names (docs/model.md §1.4, §6).

Two modules hold them: ``models/information_filter.py``, the extended information filter
(predict, the scans' update, the SPD inverses, the scan model), and ``models/tracking.py``, the
track management around it (the first estimate, gate, initiation, iterated update, restart and
the windowed NIS test). Code of the package imports from those; this module keeps the names
importable as ``models.filters`` for the code that already does (the baselines, the tests).
"""

from __future__ import annotations

from .information_filter import (  # noqa: F401
    SCAN_MODEL_TYPE,
    FilterScratch,
    ScanModel,
    batch_scan_args,
    cartesian_innovation,
    converted_offset,
    dims,
    embed_position,
    filter_scratch,
    fuse,
    fuse_one,
    info_update_one,
    logdet_2x2,
    position_block,
    position_logdet_one,
    predict,
    predict_one,
    scan_information,
    scan_jacobian,
    scan_model,
    scan_weights,
    spd_inverse,
    spd_inverse_one,
)
from .tracking import (  # noqa: F401
    TRACK_STATUS,
    Estimate,
    Scans,
    TrackParams,
    TrackState,
    chi2_upper,
    curvature_index,
    gate_distance,
    initialise,
    max_curvature_index,
    nonlinearity_index,
    prior_spread,
    refine_one,
    status_columns,
    track_params,
    track_status,
    track_update,
    track_update_one,
)
