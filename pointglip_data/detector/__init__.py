"""The grounding detector: GLIP's design at CPU scale, its training loop, inference, baselines and adapters.

Importing this package needs no torch; the modules that run the network import it through
`errors.require("torch", "detector")`, so a missing extra is one clear error.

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
