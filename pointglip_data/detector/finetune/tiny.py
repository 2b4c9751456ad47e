"""Tiny randomly initialised Grounding DINO folders (built from configs; nothing is downloaded), for the tests and
for proving the CUDA / mixed-precision / DDP paths of `tools/experiments_finetune.py --tiny-random` on a machine
without real weights. They detect nothing useful.

The vocabulary puts BERT's special tokens at bert-base-uncased's ids ([PAD] 0, [CLS] 101, [SEP] 102, '.' 1012,
'?' 1029), because transformers' Grounding DINO finds phrase boundaries by those ids, as with the real weights.
"""

from __future__ import annotations

from pathlib import Path

WORDS = ["car", "truck", "traffic", "cone", "pedestrian", "barrier", "bendy", "bus", "bicycle", "trailer"]
FIRST_WORD_ID = 2000


def bert_like_vocab() -> list[str]:
    vocab = [f"[unused{i}]" for i in range(FIRST_WORD_ID + len(WORDS))]
    for i, tok in {0: "[PAD]", 100: "[UNK]", 101: "[CLS]", 102: "[SEP]", 103: "[MASK]", 1010: ",", 1012: "."}.items():
        vocab[i] = tok
    vocab[1029] = "?"
    for i, w in enumerate(WORDS):
        vocab[FIRST_WORD_ID + i] = w
    return vocab


def save_tiny_grounding_dino(
    folder: Path, *, seed: int = 0, dropout: float = 0.1, max_text_len: int = 32, mm: bool = False
) -> Path:
    """save_pretrained of a ~0.2 M-parameter Grounding DINO (`mm`: MM-Grounding-DINO) and its processor (64-96 px
    inputs) into `folder`."""
    import torch

    from pointglip_data.detector.text import quiet_transformers

    quiet_transformers()
    from transformers import (
        BertConfig,
        BertTokenizer,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoProcessor,
        SwinConfig,
    )
    from transformers.models.grounding_dino.image_processing_pil_grounding_dino import GroundingDinoImageProcessorPil

    torch.manual_seed(seed)
    vocab = bert_like_vocab()
    tokenizer = BertTokenizer(vocab={w: i for i, w in enumerate(vocab)})
    config_class, model_class = GroundingDinoConfig, GroundingDinoForObjectDetection
    if mm:
        from transformers import MMGroundingDinoConfig, MMGroundingDinoForObjectDetection

        config_class, model_class = MMGroundingDinoConfig, MMGroundingDinoForObjectDetection
    cfg = config_class(
        backbone_config=SwinConfig(
            image_size=64,
            embed_dim=8,
            depths=[1, 1, 1, 1],
            num_heads=[1, 1, 1, 1],
            window_size=4,
            out_features=["stage2", "stage3", "stage4"],
            hidden_dropout_prob=dropout,
            drop_path_rate=dropout,
        ),
        text_config=BertConfig(
            vocab_size=len(vocab),
            hidden_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            intermediate_size=37,
            max_position_embeddings=64,
            hidden_dropout_prob=dropout,
            attention_probs_dropout_prob=dropout,
        ),
        d_model=32,
        encoder_layers=1,
        decoder_layers=2,
        encoder_attention_heads=2,
        decoder_attention_heads=2,
        encoder_ffn_dim=32,
        decoder_ffn_dim=32,
        num_queries=20,
        num_feature_levels=3,
        max_text_len=max_text_len,
        encoder_n_points=2,
        decoder_n_points=2,
        use_timm_backbone=False,
        dropout=dropout,
        attention_dropout=dropout,
        activation_dropout=dropout,
        fusion_droppath=dropout,
        fusion_dropout=dropout,
    )
    folder.mkdir(parents=True, exist_ok=True)
    model_class(cfg).save_pretrained(folder)
    image_processor = GroundingDinoImageProcessorPil(size={"shortest_edge": 64, "longest_edge": 96})
    GroundingDinoProcessor(image_processor=image_processor, tokenizer=tokenizer).save_pretrained(folder)
    return folder
