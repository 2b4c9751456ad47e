"""The grounding detector: GLIP's design at CPU scale, its training loop, inference, baselines and adapters.

The names below are the public API; each is imported on first access (PEP 562), so `import pointglip_data.detector`
needs no torch; the modules that run the network import it through `errors.require("torch", "detector")`, so a
missing extra is one clear error:

    from pointglip_data.detector import TrainConfig, train, open_backend, detect, DetectSettings

    from pointglip_data.detector.config import ModelConfig, TrainConfig
    from pointglip_data.detector.train import train             # train(cfg, split.json, val.json, images_root, run_dir)
    from pointglip_data.detector.infer import open_backend, detect, DetectSettings, resolve_categories
    from pointglip_data.detector.data import load_coco
    from pointglip_data.workflows.demo import DemoConfig, run_demo  # the whole pipeline (pointglip demo)

Modules: prompt (captions and spans), text (MiniLM / class embeddings, positive map), backbone (CNN + FPN),
fusion (bidirectional cross-attention), head (region-word alignment, boxes, centerness), assign (ATSS), losses,
boxes (box ops, NMS), data (COCO loading, augmentation), depthgeom (height above the road, hha input), model,
train, infer, checkpoint, scoring (AP for validation), baselines, records (leaf records: CocoImage, Detections), backends/ (Hugging Face adapters).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pointglip_data.lazy import lazy_exports

# name -> module (relative to this package) that defines it
_EXPORTS = {
    # settings
    "ModelConfig": "config",
    "TrainConfig": "config",
    "FinetuneConfig": "finetune.config",
    "DetectSettings": "infer",
    # records and the backend protocol
    "CocoImage": "records",
    "Detections": "records",
    "DetectorBackend": "records",
    # data
    "load_coco": "data",
    # training
    "train": "train",
    "TrainResult": "train",
    "read_metrics": "train",
    "finetune": "finetune.loop",
    # inference
    "open_backend": "infer",
    "detect": "infer",
    "resolve_categories": "infer",
}

__all__ = [
    "CocoImage",
    "DetectSettings",
    "DetectorBackend",
    "Detections",
    "FinetuneConfig",
    "ModelConfig",
    "TrainConfig",
    "TrainResult",
    "detect",
    "finetune",
    "load_coco",
    "open_backend",
    "read_metrics",
    "resolve_categories",
    "train",
]
__getattr__, __dir__ = lazy_exports(__name__, globals(), _EXPORTS, __all__)

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs only
    from pointglip_data.detector.config import ModelConfig, TrainConfig
    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.finetune.config import FinetuneConfig
    from pointglip_data.detector.finetune.loop import finetune
    from pointglip_data.detector.infer import DetectSettings, detect, open_backend, resolve_categories
    from pointglip_data.detector.records import CocoImage, Detections, DetectorBackend
    from pointglip_data.detector.train import TrainResult, read_metrics, train
