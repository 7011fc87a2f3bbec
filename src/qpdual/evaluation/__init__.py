"""Evaluation of every run: the per-tick log, metrics with thresholds, the similarity to
the demonstrations (the KL divergence Pairet et al. 2018 propose), the report folder and
which skill to reteach, and an optional headless video.

- :mod:`~qpdual.evaluation.log`         :class:`RunLog`, :class:`RunMetadata` (NPZ + JSON)
- :mod:`~qpdual.evaluation.metrics`     :func:`compute_metrics`, :class:`Thresholds`
- :mod:`~qpdual.evaluation.similarity`  :func:`kl_similarity`
- :mod:`~qpdual.evaluation.report`      :func:`write_report`, :func:`reteach_advice`
- :mod:`~qpdual.evaluation.plots`       the report's PNG figures (matplotlib, Agg)
- :mod:`~qpdual.evaluation.video`       headless MuJoCo rendering (the only MuJoCo import
  here; not imported by this package)
- :mod:`~qpdual.evaluation.html_report` ``report.html`` (:func:`write_html_report`) and
  ``campaign.html`` (:func:`write_campaign_html`): one self-contained file each
- :mod:`~qpdual.evaluation.replay`      ``qpdual replay``: the run in 3-D with viser (the
  ``replay`` extra), live on 127.0.0.1 or as an offline ``replay.html``
- :mod:`~qpdual.evaluation.figures`     ``qpdual figures``: the paper's four figures
"""

from qpdual.evaluation.log import (
    FORCE_BAND_FACTORS,
    PHASES,
    SIDES,
    SKILL_ROLES,
    EvaluationError,
    ObstacleEvent,
    RunLog,
    RunMetadata,
    quaternion_angle,
    quaternion_from_matrix,
)
from qpdual.evaluation.metrics import (
    Metric,
    Metrics,
    Thresholds,
    compute_metrics,
    read_metrics_json,
    write_metrics_json,
)
from qpdual.evaluation.report import (
    RETEACH_MAP,
    Report,
    ReteachAdvice,
    reteach_advice,
    summary_table,
    write_report,
)
from qpdual.evaluation.similarity import Similarity, Trajectory, behaviour_features, kl_similarity

__all__ = [
    "FORCE_BAND_FACTORS", "PHASES", "SIDES", "SKILL_ROLES", "EvaluationError", "ObstacleEvent", "RunLog",
    "RunMetadata", "quaternion_angle", "quaternion_from_matrix", "Metric", "Metrics", "Thresholds",
    "compute_metrics", "read_metrics_json", "write_metrics_json", "RETEACH_MAP", "Report", "ReteachAdvice",
    "reteach_advice", "summary_table", "write_report", "Similarity", "Trajectory", "behaviour_features",
    "kl_similarity",
]
