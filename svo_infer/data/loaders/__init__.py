"""One reader and one writer per published format, each returning the canonical track table
(:mod:`svo_infer.data.schema`): NGSIM (``ngsim``), HighD (``highd``), conv-social-pooling
``.mat`` (``cspmat``), INTERACTION ``vehicle_tracks_NNN.csv`` with its lanelet2 map
(``interaction``), CommonRoad XML (``commonroad``) and the shared Frenet step of the map-based
formats (``frenet``).

May import: :mod:`svo_infer.data` modules (schema, road frame, lanes, plausibility) and third-
party readers. Imported by: :mod:`svo_infer.data.io` (format detection) and the package root.
"""

from svo_infer.data.loaders.ngsim import (
    read_ngsim,
    write_ngsim,
    ngsim_to_canonical,
    NGSIM_COLUMNS,
    FT,
    NGSIM_FRAME_RATE,
)
from svo_infer.data.loaders.highd import (
    read_highd,
    write_highd,
    HIGHD_TRACK_COLUMNS,
    HIGHD_META_COLUMNS,
    HIGHD_RECORDING_COLUMNS,
)
from svo_infer.data.loaders.cspmat import (
    read_csp_mat,
    write_csp_mat,
    CSP_DATASETS,
)
from svo_infer.data.loaders.interaction import (
    read_interaction,
    write_interaction,
    INTERACTION_COLUMNS,
    INTERACTION_PEDESTRIAN_COLUMNS,
    INTERACTION_AGENT_TYPES,
)
from svo_infer.data.loaders.commonroad import (
    read_commonroad,
    write_commonroad,
    COMMONROAD_VEHICLE_TYPES,
)

__all__ = [
    "read_ngsim",
    "write_ngsim",
    "ngsim_to_canonical",
    "NGSIM_COLUMNS",
    "FT",
    "NGSIM_FRAME_RATE",
    "read_highd",
    "write_highd",
    "HIGHD_TRACK_COLUMNS",
    "HIGHD_META_COLUMNS",
    "HIGHD_RECORDING_COLUMNS",
    "read_csp_mat",
    "write_csp_mat",
    "CSP_DATASETS",
    "read_interaction",
    "write_interaction",
    "INTERACTION_COLUMNS",
    "INTERACTION_PEDESTRIAN_COLUMNS",
    "INTERACTION_AGENT_TYPES",
    "read_commonroad",
    "write_commonroad",
    "COMMONROAD_VEHICLE_TYPES",
]
