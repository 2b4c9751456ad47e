"""The COCO layer shared by every stage: ground truth (`CocoDataset`) and results (`CocoResults`), read once,
validated with one set of rules and one-line CocoFormatError messages, and held as numpy columns.

convert writes files this layer accepts; fewshot, the detector (train / detect) and evaluate read through it.
"""

from pointglip_data.coco.dataset import CocoDataset, load_dataset, parse_coco_json, read_coco_json
from pointglip_data.coco.results import RESULT_FIELDS, CocoResults, load_results, result_problem

__all__ = [
    "RESULT_FIELDS",
    "CocoDataset",
    "CocoResults",
    "load_dataset",
    "load_results",
    "parse_coco_json",
    "read_coco_json",
    "result_problem",
]
