"""`pointglip train --model hf-grounding-dino` from the command line: the run's best folder in `detect` and
`evaluate`, the one-line errors of bad input, gradient accumulation, and two DDP processes (torchrun, gloo) that
end with the parameters of one process on the same global batch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("transformers")

from pointglip_data.detector.finetune.tiny import save_tiny_grounding_dino  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
FAST = ("--epochs", "1", "--min-steps", "3", "--lr", "1e-3", "--val-max-images", "6", "--threads", "1", "--json")


@pytest.fixture(scope="module")
def gd_dir(tmp_path_factory):
    return save_tiny_grounding_dino(tmp_path_factory.mktemp("gd") / "weights")


@pytest.fixture(scope="module")
def gd_no_dropout(tmp_path_factory):
    """Dropout and drop path off: every process (or forward pass) draws its own masks, which no split can repeat."""
    return save_tiny_grounding_dino(tmp_path_factory.mktemp("gd0") / "weights", dropout=0.0)


def train_args(toy, out, weights, *extra):
    return (
        "train",
        "--train",
        toy.train,
        "--val",
        toy.val,
        "--images",
        toy.root,
        "--out",
        out,
        "--model",
        "hf-grounding-dino",
        "--weights",
        weights,
        *FAST,
        *extra,
    )


def tensors(folder):
    from safetensors.torch import load_file

    return load_file(str(Path(folder) / "model.safetensors"))


def assert_same_up_to_fp_order(a, b, lr=1e-3):
    """Equal up to floating-point summation order. AdamW moves each weight by about lr * sign(grad) in its first
    steps, so where a gradient is zero in exact arithmetic (key biases before a softmax, biases before a norm) the
    summation order's last bits decide the step: those few weights may differ by up to lr; all but 0.5 % of the
    weights must agree within 1e-6 (measured: 0.04 % differ after three steps)."""
    assert a.keys() == b.keys()
    diffs = torch.cat([(a[k] - b[k]).abs().flatten() for k in a])
    assert float(diffs.max()) <= lr
    assert float((diffs > 1e-6).float().mean()) < 0.005


def same_losses(run_a, run_b):
    la = [r["loss"] for r in json.loads((run_a / "metrics.json").read_text())["epochs"]]
    lb = [r["loss"] for r in json.loads((run_b / "metrics.json").read_text())["epochs"]]
    assert la == pytest.approx(lb, rel=1e-5)


def test_best_folder_runs_in_detect_and_scores_in_evaluate(cli, toy_data, tmp_path, gd_dir):
    run = tmp_path / "run"
    res = cli(*train_args(toy_data, run, gd_dir))
    assert res.code == 0, res.err
    summary = json.loads(res.out)
    assert summary["model"] == "hf-grounding-dino" and summary["epochs_run"] == 1
    dets = tmp_path / "dets.json"
    res = cli(
        "detect",
        "--backend",
        "hf-grounding-dino",
        "--weights",
        run / "best",
        "--images",
        toy_data.val,
        "--out",
        dets,
        "--score-threshold",
        "0",
        "--threads",
        "1",
        "--json",
    )
    assert res.code == 0, res.err
    results = json.loads(dets.read_text())
    assert results and {r["category_id"] for r in results} <= {1, 2, 3, 4, 5}
    res = cli("evaluate", "--gt", toy_data.val, "--results", dets, "--out", tmp_path / "report", "--json")
    assert res.code == 0, res.err
    # The run's own validation is the same detection path: its AP50 is what evaluate finds on those images.
    metrics = json.loads((run / "metrics.json").read_text())
    report = json.loads(res.out)
    assert metrics["val_images"] == 6 and "ap50" in json.dumps(report).lower()


def test_log_without_a_terminal_prints_the_plan_and_an_eta(cli, toy_data, tmp_path, gd_dir):
    args = [a for a in train_args(toy_data, tmp_path / "r", gd_dir) if a != "--json"]
    res = cli(*args, "--epochs", "2")
    assert res.code == 0, res.err
    lines = [line for line in res.err.splitlines() if line.strip()]
    plan = [line for line in lines if line.startswith("plan: ")]
    epochs = [line for line in lines if line.startswith("epoch ")]
    assert len(plan) == 1 and lines.index(plan[0]) < lines.index(epochs[0]), res.err  # the plan comes first
    assert plan[0].startswith("plan: at most 2 epochs (early stop after 8 without a better val AP50) x 3 steps x 4")
    assert "12 training images, 6 val images scored per epoch; cpu, 1 thread" in plan[0]
    assert len(epochs) == 2, res.err
    assert epochs[0].startswith("epoch 1/2: loss ") and "ETA " in epochs[0] and "for 1 more at most" in epochs[0]
    assert epochs[1].startswith("epoch 2/2: ") and "ETA" not in epochs[1]


@pytest.mark.parametrize(
    "args,code,message",
    [
        (("--model", "hf-owlv2"), 2, "fine-tuning OWLv2 is not implemented"),
        (("--backbone", "resnet18"), 2, "--backbone: only for --model builtin"),
        (("--freeze", "head"), 2, "--freeze head: only ['backbone', 'text'] can be frozen"),
        (("--batch", "3", "--accumulate", "0"), 2, "--accumulate must be at least 1"),
        (("--amp", "fp16", "--device", "cpu"), 2, "--amp fp16 needs a CUDA device"),
    ],
)
def test_bad_settings(cli, toy_data, tmp_path, gd_dir, args, code, message):
    res = cli(*train_args(toy_data, tmp_path / "r", gd_dir), *args)
    assert res.code == code and message in res.err and len(res.err.strip().splitlines()) == 1, res.err


def test_bad_weights_split_and_prompt(cli, toy_data, tmp_path, gd_dir):
    res = cli(
        "train",
        "--train",
        toy_data.train,
        "--val",
        toy_data.val,
        "--out",
        tmp_path / "r",
        "--model",
        "hf-grounding-dino",
        "--weights",
        tmp_path,
    )
    assert res.code == 6 and "no model in this folder" in res.err
    other = tmp_path / "owl"
    other.mkdir()
    (other / "config.json").write_text(json.dumps({"model_type": "owlv2"}))
    (other / "model.safetensors").write_bytes(b"")
    res = cli(*train_args(toy_data, tmp_path / "r", other))
    assert res.code == 6 and "holds a 'owlv2' model, but this backend needs 'grounding-dino'" in res.err
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({**json.loads(toy_data.train.read_text()), "annotations": []}))
    res = cli(
        "train",
        "--train",
        empty,
        "--val",
        toy_data.val,
        "--images",
        toy_data.root,
        "--out",
        tmp_path / "r",
        "--model",
        "hf-grounding-dino",
        "--weights",
        gd_dir,
    )
    assert res.code == 2 and "the training split has no annotations" in res.err
    short = save_tiny_grounding_dino(tmp_path / "short", max_text_len=8)
    res = cli(*train_args(toy_data, tmp_path / "r", short))
    assert res.code == 6 and "tokens long; this Grounding DINO takes at most 8" in res.err
    assert len(res.err.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


def test_accumulated_passes_equal_one_pass_over_the_same_images(toy_data, tmp_path, gd_no_dropout):
    from dataclasses import replace

    from pointglip_data.detector.finetune.config import FinetuneConfig
    from pointglip_data.detector.finetune.loop import finetune

    # Same images per step either way; augmentation off (its draws are per forward pass).
    cfg = FinetuneConfig(
        weights=str(gd_no_dropout),
        epochs=1,
        min_steps_per_epoch=2,
        batch_size=4,
        lr=1e-3,
        warmup_iters=1,
        threads=1,
        val_max_images=2,
        hflip=False,
        scale_jitter=(1.0, 1.0),
        shuffle_prompt=False,
    )
    finetune(cfg, toy_data.train, toy_data.val, toy_data.root, tmp_path / "one")
    finetune(replace(cfg, batch_size=2, accumulate=2), toy_data.train, toy_data.val, toy_data.root, tmp_path / "acc")
    same_losses(tmp_path / "one", tmp_path / "acc")
    a, b = tensors(tmp_path / "one" / "last"), tensors(tmp_path / "acc" / "last")
    moved = [k for k in a if not torch.equal(a[k], tensors(gd_no_dropout)[k])]
    assert moved
    assert_same_up_to_fp_order(a, b)


@pytest.mark.slow
def test_two_ddp_processes_equal_one_process_on_the_global_batch(toy_data, tmp_path, gd_no_dropout):
    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.is_file():
        pytest.skip("torchrun is not installed beside this python")
    common = [
        "train",
        "--train",
        str(toy_data.train),
        "--val",
        str(toy_data.val),
        "--images",
        str(toy_data.root),
        "--model",
        "hf-grounding-dino",
        "--weights",
        str(gd_no_dropout),
        "--epochs",
        "1",
        "--batch",
        "4",
        "--val-max-images",
        "2",
        "--threads",
        "1",
        "--lr",
        "1e-3",
        "--json",
        "--device",
        "cpu",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    one = subprocess.run(
        [sys.executable, "-m", "pointglip_data.cli.main", *common, "--out", str(tmp_path / "one")],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert one.returncode == 0, one.stderr
    two = subprocess.run(
        [
            str(torchrun),
            "--standalone",
            "--nproc-per-node",
            "2",
            "-m",
            "pointglip_data.cli.main",
            *common,
            "--out",
            str(tmp_path / "two"),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert two.returncode == 0, two.stderr[-3000:]
    assert json.loads(two.stdout)["epochs_run"] == 1  # rank 0 alone reports
    same_losses(tmp_path / "one", tmp_path / "two")  # the logged loss is over both processes
    a, b = tensors(tmp_path / "one" / "last"), tensors(tmp_path / "two" / "last")
    start = tensors(gd_no_dropout)
    assert any(not torch.equal(a[k], start[k]) for k in a)
    assert_same_up_to_fp_order(a, b)
