"""Detector backends: the built-in model and adapters for GLIP-family weights a user has on disk.

Every backend has `name`, `known_names(names) -> names it can score`, and `predict(images, names) -> [Detections]`
returning candidate boxes before NMS; `pointglip_data.detector.infer.detect` does thresholds, per-class NMS and COCO
output the same way for all of them.
"""

BACKENDS = ("builtin", "hf-grounding-dino", "hf-owlv2", "random-boxes", "depth-blob")
