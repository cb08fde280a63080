"""Dataset layer: NGSIM, HighD, INTERACTION, CommonRoad and conv-social-pooling ``.mat``
loaders into the canonical track table (:mod:`svo_infer.data.schema`), road frames
(:mod:`svo_infer.data.roadframe`, :mod:`svo_infer.data.lanes`), plausibility checks,
resampling, neighbours, and the builders of SVO-estimation windows and prediction clips.

May import: nothing of the package (the lowest layer); numpy, pandas, scipy, torch, and the map
libraries (lanelet2, commonroad-io) when installed.
"""

from svo_infer.data.containers import ACTION_LAYOUT, CLIP_STATE_LAYOUT, STATE_LAYOUT, Clips, Windows
from svo_infer.data.files import CACHE_ENV, DEFAULT_CACHE, atomic_write, cache_directory
from svo_infer.data.freeflow import free_flow_speed
from svo_infer.data.io import describe, format_description, read_tracks
from svo_infer.data.lanes import Lanelet, RoadMap, read_lanelet_osm, write_lanelet_osm
from svo_infer.data.loaders.commonroad import read_commonroad, write_commonroad
from svo_infer.data.loaders.cspmat import read_csp_mat, write_csp_mat
from svo_infer.data.loaders.highd import read_highd, write_highd
from svo_infer.data.loaders.interaction import read_interaction, write_interaction
from svo_infer.data.loaders.ngsim import read_ngsim, write_ngsim
from svo_infer.data.neighbours import assign_neighbours
from svo_infer.data.plausible import check_plausible
from svo_infer.data.resample import resample
from svo_infer.data.roadframe import ReferenceLine, fit_reference
from svo_infer.data.schema import (
    CANONICAL_COLUMNS,
    DTYPES,
    NEIGHBOUR_COLUMNS,
    DataError,
    validate_tracks,
)
from svo_infer.data.windows import clips, split, windows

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
    "atomic_write",
    "cache_directory",
    "CACHE_ENV",
    "DEFAULT_CACHE",
]
