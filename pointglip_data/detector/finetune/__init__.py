"""Fine-tuning pretrained Hugging Face grounding detectors (Grounding DINO, MM-Grounding-DINO) on the toolkit's
COCO splits: `pointglip train --model hf-grounding-dino --weights DIR` (docs/detector.md).

Modules: `config` (the run's settings), `inputs` (images in the run's encoding, augmentation, the caption and the
labels transformers' loss reads), `model` (loading, freezing, GLIP prompt tuning, optimiser groups, HF run
folders), `predict` (a folder's candidates as `detect` computes them), `distributed` (torchrun / DDP), `loop` (the
training loop on `detector.train`'s shared pieces), `tiny` (tiny random models for tests and code-path checks).
"""
