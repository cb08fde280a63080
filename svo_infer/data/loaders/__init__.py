"""One reader and one writer per published format, each returning the canonical track table
(:mod:`svo_infer.data.schema`): NGSIM (``ngsim``), HighD (``highd``), conv-social-pooling
``.mat`` (``cspmat``), INTERACTION ``vehicle_tracks_NNN.csv`` with its lanelet2 map
(``interaction``), CommonRoad XML (``commonroad``) and the shared Frenet step of the map-based
formats (``frenet``).

May import: :mod:`svo_infer.data` modules (schema, road frame, lanes, plausibility) and third-
party readers. Imported by: :mod:`svo_infer.data.io` (format detection) and the package root.
"""

from svo_infer.data.loaders.commonroad import (
    COMMONROAD_VEHICLE_TYPES,
    read_commonroad,
    write_commonroad,
)
from svo_infer.data.loaders.cspmat import (
    CSP_DATASETS,
    read_csp_mat,
    write_csp_mat,
)
from svo_infer.data.loaders.highd import (
    HIGHD_META_COLUMNS,
    HIGHD_RECORDING_COLUMNS,
    HIGHD_TRACK_COLUMNS,
    read_highd,
    write_highd,
)
from svo_infer.data.loaders.interaction import (
    INTERACTION_AGENT_TYPES,
    INTERACTION_COLUMNS,
    INTERACTION_PEDESTRIAN_COLUMNS,
    read_interaction,
    write_interaction,
)
from svo_infer.data.loaders.ngsim import (
    FT,
    NGSIM_COLUMNS,
    NGSIM_FRAME_RATE,
    ngsim_to_canonical,
    read_ngsim,
    write_ngsim,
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
