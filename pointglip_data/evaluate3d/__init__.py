"""nuScenes 3D detection evaluation (the devkit's DetectionEval, detection_cvpr_2019, vectorised) and its results file.

Evaluation: `evaluate3d(dataroot, version, results_path, split)` -> `Evaluation3D` (`.summary()` is the devkit's
metrics_summary.json); `write_report(ev, out_dir)` writes the report folder.

Tracking: `evaluate_tracking(dataroot, version, tracks_path, split)` -> `TrackingEvaluation` (the devkit's
TrackingEval, tracking_nips_2019; `.summary()` is its metrics_summary.json).

Results files: `load_results(path, sample_tokens=...)` / `validate_results(obj, source, sample_tokens=...)` ->
`DetectionResults` (arrays), raising `pointglip_data.errors.ResultsFormatError` (exit 9) with one line naming the
file and entry. Extensions the devkit ignores: top-level `open_vocabulary_results` (`EXTENSION_RESULTS`) for
classes outside the 10 detection classes, and a per-box `pointglip` object (`EXTENSION_BOX`).
"""

from pointglip_data.evaluate3d.config import (
    ATTRIBUTE_NAMES,
    CVPR_2019,
    DETECTION_NAMES,
    NIPS_2019,
    TP_METRICS,
    TRACKING_NAMES,
    DetectionConfig,
    TrackingConfig,
)
from pointglip_data.evaluate3d.evaluator import Evaluation3D, evaluate3d, evaluate_arrays
from pointglip_data.evaluate3d.groundtruth import GroundTruth, load_ground_truth
from pointglip_data.evaluate3d.report import write_report
from pointglip_data.evaluate3d.results import (
    EXTENSION_BOX,
    EXTENSION_RESULTS,
    DetectionResults,
    load_results,
    validate_results,
)
from pointglip_data.evaluate3d.splits import EvalSplit, resolve_split
from pointglip_data.evaluate3d.tracking import TrackingEvaluation, evaluate_tracking

__all__ = [
    "ATTRIBUTE_NAMES",
    "CVPR_2019",
    "DETECTION_NAMES",
    "NIPS_2019",
    "TRACKING_NAMES",
    "EXTENSION_BOX",
    "EXTENSION_RESULTS",
    "TP_METRICS",
    "DetectionConfig",
    "DetectionResults",
    "EvalSplit",
    "Evaluation3D",
    "GroundTruth",
    "TrackingConfig",
    "TrackingEvaluation",
    "evaluate3d",
    "evaluate_arrays",
    "evaluate_tracking",
    "load_ground_truth",
    "load_results",
    "resolve_split",
    "validate_results",
    "write_report",
]
