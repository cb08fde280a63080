"""Dataset layer: NGSIM, HighD, INTERACTION, CommonRoad and conv-social-pooling ``.mat``
loaders into the canonical track table (:mod:`svo_infer.data.schema`), road frames
(:mod:`svo_infer.data.roadframe`, :mod:`svo_infer.data.lanes`), plausibility checks,
resampling, neighbours, and the builders of SVO-estimation windows and prediction clips."""

from .commonroad import read_commonroad, write_commonroad
from .containers import ACTION_LAYOUT, CLIP_STATE_LAYOUT, STATE_LAYOUT, Clips, Windows
from .cspmat import read_csp_mat, write_csp_mat
from .freeflow import free_flow_speed
from .highd import read_highd, write_highd
from .interaction import read_interaction, write_interaction
from .io import describe, format_description, read_tracks
from .lanes import Lanelet, RoadMap, read_lanelet_osm, write_lanelet_osm
from .neighbours import assign_neighbours
from .ngsim import read_ngsim, write_ngsim
from .plausible import check_plausible
from .resample import resample
from .roadframe import ReferenceLine, fit_reference
from .schema import CANONICAL_COLUMNS, DTYPES, NEIGHBOUR_COLUMNS, DataError, validate_tracks
from .windows import clips, split, windows

__all__ = [
    "Windows",
    "Clips",
    "STATE_LAYOUT",
    "ACTION_LAYOUT",
    "CLIP_STATE_LAYOUT",
    "DataError",
    "CANONICAL_COLUMNS",
    "DTYPES",
    "NEIGHBOUR_COLUMNS",
    "validate_tracks",
    "read_ngsim",
    "write_ngsim",
    "read_highd",
    "write_highd",
    "read_csp_mat",
    "write_csp_mat",
    "read_interaction",
    "write_interaction",
    "read_commonroad",
    "write_commonroad",
    "read_lanelet_osm",
    "write_lanelet_osm",
    "Lanelet",
    "RoadMap",
    "ReferenceLine",
    "fit_reference",
    "check_plausible",
    "free_flow_speed",
    "read_tracks",
    "describe",
    "format_description",
    "resample",
    "assign_neighbours",
    "windows",
    "clips",
    "split",
]
