"""Fine-tuning pretrained Hugging Face grounding detectors (Grounding DINO) on the toolkit's COCO splits.

`config` (the run's settings), `inputs` (images, augmentation, captions and labels as transformers' loss reads
them), `model` (loading, freezing, prompt tuning, optimiser groups, saving HF folders), `distributed` (torchrun /
DDP), `loop` (the training loop: early stopping on validation AP50, best/last folders, metrics, resume).
"""
