"""Broken Hugging Face weight folders: the same broken folder gives one line naming it and what is wrong (exit 6,
ModelError, nothing written) in `detect --backend hf-grounding-dino` and `train --model hf-grounding-dino`. The
folders are tiny random models made in the test (no download); a short HF run ends with a detect hint that works
for it and no transformers progress bars on stderr."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from helpers import assert_one_line_error

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from pointglip_data.detector.finetune.tiny import save_tiny_grounding_dino  # noqa: E402
from pointglip_data.errors import ModelError  # noqa: E402

FAST = ("--epochs", "1", "--min-steps", "2", "--val-max-images", "2", "--threads", "1")


def _truncate(folder):
    f = folder / "model.safetensors"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def _random(folder):
    f = folder / "model.safetensors"
    f.write_bytes(np.random.default_rng(1).bytes(f.stat().st_size))


def _another_size(folder):
    cfg = json.loads((folder / "config.json").read_text())
    cfg["d_model"] *= 2  # a config.json of a larger model beside these weights
    (folder / "config.json").write_text(json.dumps(cfg))


def _no_tokenizer(folder):
    for name in ("tokenizer.json", "tokenizer_config.json", "vocab.txt", "special_tokens_map.json"):
        (folder / name).unlink(missing_ok=True)


def _no_image_processor(folder):
    for name in ("processor_config.json", "preprocessor_config.json"):
        (folder / name).unlink(missing_ok=True)


# breakage -> what the one line says after "<folder>: "
CASES = {
    "truncated model.safetensors": (_truncate, "the weights file is not readable (truncated or another kind of file?"),
    "random model.safetensors": (_random, "the weights file is not readable (truncated or another kind of file?"),
    "config.json of another size": (_another_size, "the weights do not fit config.json (tensors of other shapes"),
    "no tokenizer files": (_no_tokenizer, "no tokenizer files in this folder (needs one of tokenizer.json"),
    "no image processor": (_no_image_processor, "no image processor settings in this folder"),
}


@pytest.fixture(scope="module")
def gd_dir(tmp_path_factory):
    return save_tiny_grounding_dino(tmp_path_factory.mktemp("gd") / "weights")


def _commands(weights, toy, out):
    yield "detect", ("detect", "--backend", "hf-grounding-dino", "--weights", weights, "--images", toy.val,
                     "--out", out / "d.json", "--threads", "1")  # fmt: skip
    yield "train", ("train", "--model", "hf-grounding-dino", "--weights", weights, "--train", toy.train,
                    "--val", toy.val, "--images", toy.root, "--out", out / "run", *FAST)  # fmt: skip


@pytest.mark.parametrize("case", list(CASES))
def test_a_broken_weights_folder_gives_one_line_in_detect_and_train(cli, toy_data, gd_dir, tmp_path, case):
    breaks, message = CASES[case]
    bad = tmp_path / "weights"
    shutil.copytree(gd_dir, bad)
    breaks(bad)
    ran = []
    for label, args in _commands(bad, toy_data, tmp_path / "out"):
        r = cli(*args)
        line = assert_one_line_error(r, ModelError.exit_code, f"{bad}: {message}")
        assert "caption" not in line and "phrases" not in line, (label, line)  # not blamed on the prompt
        assert not (tmp_path / "out").exists(), label
        ran.append(label)
    assert ran == ["detect", "train"]


@pytest.mark.slow
def test_an_hf_run_ends_with_a_detect_hint_that_works_and_no_progress_bars(cli, toy_data, gd_dir, tmp_path):
    run = tmp_path / "run"
    r = cli("train", "--model", "hf-grounding-dino", "--weights", gd_dir, "--train", toy_data.train, "--val",
            toy_data.val, "--images", toy_data.root, "--out", run, *FAST)  # fmt: skip
    assert r.code == 0, r.err
    assert "Writing model shards" not in r.err and "it/s]" not in r.err, r.err
    hint = next(ln for ln in r.out.splitlines() if ln.startswith("next: pointglip detect"))
    assert f"--backend hf-grounding-dino --weights {run / 'best'}" in hint
    args = hint.removeprefix("next: pointglip ").split()
    args[args.index("--out") + 1] = str(tmp_path / "d.json")
    r = cli(*args, "--threads", "1")
    assert r.code == 0, r.err
    assert (tmp_path / "d.json").is_file()
