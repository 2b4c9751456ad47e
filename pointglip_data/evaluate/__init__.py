"""COCO bbox evaluation identical to pycocotools' COCOeval, vectorised with numpy, plus the report it writes.

from pointglip_data.evaluate import evaluate, write_report
report = evaluate("coco_val.json", "dets.json")      # or dicts, lists, arrays
report.stats, report.category("car").ap, report.counts.tp
write_report(report, "report/")                       # report.json, report.md, plots/*.png
"""

from pointglip_data.evaluate.coco import CocoDetections, CocoGroundTruth, load_detections, load_ground_truth
from pointglip_data.evaluate.evaluator import evaluate, evaluate_arrays, resolve_categories
from pointglip_data.evaluate.iou import box_iou_xywh
from pointglip_data.evaluate.report import CategoryResult, Counts, EvalReport
from pointglip_data.evaluate.settings import EvalSettings
from pointglip_data.evaluate.summary import STAT_NAMES
from pointglip_data.evaluate.writer import ReportFiles, write_report

__all__ = [
    "STAT_NAMES",
    "CategoryResult",
    "CocoDetections",
    "CocoGroundTruth",
    "Counts",
    "EvalReport",
    "EvalSettings",
    "ReportFiles",
    "box_iou_xywh",
    "evaluate",
    "evaluate_arrays",
    "load_detections",
    "load_ground_truth",
    "resolve_categories",
    "write_report",
]
