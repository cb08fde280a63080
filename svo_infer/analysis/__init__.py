"""What is read off posteriors: merge events in a recording (``events``), the external validity of
SVO for merge outcomes (``validity``: AUC, cross-validated log-loss gain, the report) and the
figures users look at (``plots``).

May import: every layer below (:mod:`svo_infer.data` … :mod:`svo_infer.temporal`); not
:mod:`svo_infer.workflows`, :mod:`svo_infer.sim` or the CLI.
"""

from svo_infer.analysis.events import (
    EVENT_COLUMNS,
    OUTCOMES,
    bare_table,
    find_merges,
    merges,
)
from svo_infer.analysis.plots import (
    DPI,
    SVO_REFERENCES,
    plot_case_study,
    plot_posterior,
    plot_road_snapshot,
    plot_speed_profiles,
    plot_svo_heatmap,
    plot_svo_trace,
)
from svo_infer.analysis.statistics import (
    auc,
    bootstrap_auc,
    bootstrap_mean,
    cross_validate,
    fit_logistic,
    predict_logistic,
    roc_curve,
    wilson_interval,
)
from svo_infer.analysis.validity import ValidityReport, validate_merges

__all__ = [
    "find_merges",
    "merges",
    "bare_table",
    "EVENT_COLUMNS",
    "OUTCOMES",
    "plot_svo_trace",
    "plot_speed_profiles",
    "plot_road_snapshot",
    "plot_case_study",
    "plot_posterior",
    "plot_svo_heatmap",
    "SVO_REFERENCES",
    "DPI",
    "ValidityReport",
    "validate_merges",
    "auc",
    "bootstrap_auc",
    "bootstrap_mean",
    "wilson_interval",
    "roc_curve",
    "fit_logistic",
    "predict_logistic",
    "cross_validate",
]
