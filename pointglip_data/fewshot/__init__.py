"""Few-shot and percentage training splits from a COCO file, by the field's protocols (TFA, DeFRCN, GLIP).

from pointglip_data.fewshot import FewshotConfig, make_splits, write_splits
result = make_splits("coco_train.json", FewshotConfig(protocol="instances", shots=(10,), seeds=(0,)))
result["instances_10shot_seed0"].coco      # the COCO dict; write_splits(result, "splits/") writes the files
"""

from pointglip_data.fewshot.coco import CocoSource, load_coco
from pointglip_data.fewshot.config import SAMPLER_VERSION, FewshotConfig
from pointglip_data.fewshot.output import MANIFEST_NAME, VALIDATION_NAME, write_splits
from pointglip_data.fewshot.splits import Split, SplitsResult, make_splits, split_name

__all__ = [
    "MANIFEST_NAME",
    "SAMPLER_VERSION",
    "VALIDATION_NAME",
    "CocoSource",
    "FewshotConfig",
    "Split",
    "SplitsResult",
    "load_coco",
    "make_splits",
    "split_name",
    "write_splits",
]
