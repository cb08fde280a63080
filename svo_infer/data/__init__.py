"""Dataset layer: NGSIM, HighD and conv-social-pooling ``.mat`` loaders into the canonical
track table (:mod:`svo_infer.data.schema`), resampling, neighbours, and the builders of
SVO-estimation windows and prediction clips."""

from .containers import ACTION_LAYOUT, CLIP_STATE_LAYOUT, STATE_LAYOUT, Clips, Windows
from .cspmat import read_csp_mat, write_csp_mat
from .highd import read_highd, write_highd
from .io import describe, format_description, read_tracks
from .neighbours import assign_neighbours
from .ngsim import read_ngsim, write_ngsim
from .resample import resample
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
    "read_tracks",
    "describe",
    "format_description",
    "resample",
    "assign_neighbours",
    "windows",
    "clips",
    "split",
]
