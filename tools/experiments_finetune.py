"""The seed experiment with a pretrained Grounding DINO: few-shot fine-tunes on convert's depth maps (GPU machine).

    # real weights (a save_pretrained folder, e.g. IDEA-Research/grounding-dino-tiny saved to disk), one GPU:
    python tools/experiments_finetune.py --work /scratch/ft --weights /models/grounding-dino-tiny --data CONVERTED
    # four GPUs per run (torchrun, DDP), bf16:
    python tools/experiments_finetune.py --work /scratch/ft --weights W --data CONVERTED --nproc 4 --amp bf16
    # prove the CUDA / AMP / DDP paths without weights: a tiny random model (scores mean nothing)
    python tools/experiments_finetune.py --work /tmp/ft --tiny-random --shots 1 --epochs 2 --nproc 2

For every K in --shots and seed in --seeds: a K-shot instance split of the training file (fewshot's TFA protocol),
`pointglip train --model hf-grounding-dino` with early stopping on val AP50 (patience 8, the seed's), then
`pointglip detect --backend hf-grounding-dino --weights RUN/best` on the whole val file and the toolkit's evaluator
on the split's classes. Without --data, a synthetic dataset is made and converted first (as
tools/experiments_detector.py does). Every run's result lands in WORK/results.json as it finishes (a rerun skips
finished runs); the table (AP, AP50, AP75, best epoch, seconds per epoch and per validation) is printed and
written to WORK/results.md. No GPU was lent while this was written: the table in docs/detector.md is empty until
someone runs it on one.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from pointglip_data.io.jsonio import write_json


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="working folder (splits, runs, results)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--weights", type=Path, help="a Hugging Face GroundingDinoForObjectDetection folder")
    src.add_argument("--tiny-random", action="store_true", help="a tiny random model (proves the code paths only)")
    p.add_argument("--data", type=Path, default=None, help="convert's output folder (default: make a synthetic one)")
    p.add_argument("--scenes", type=int, default=10)
    p.add_argument("--samples-per-scene", type=int, default=10)
    p.add_argument("--scale", type=float, default=0.25)
    p.add_argument("--shots", default="1,3,5,10")
    p.add_argument("--seeds", default="0")
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--patience", type=int, default=8)
    p.add_argument("--batch", type=int, default=4, help="images per forward pass over all processes")
    p.add_argument("--accumulate", type=int, default=1)
    p.add_argument("--tune", default="all", help="all or prompt")
    p.add_argument("--freeze", default="", help="comma list of backbone, text")
    p.add_argument("--input", default="auto", help="input encoding: auto, rendering or hha")
    p.add_argument("--amp", default="auto", help="auto (bf16 on CUDA), off, bf16, fp16")
    p.add_argument("--device", default="auto")
    p.add_argument("--nproc", type=int, default=1, help="processes (GPUs) per run, through torchrun")
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--val-max-images", type=int, default=150, help="val images scored per epoch (early stopping)")
    return p.parse_args(argv)


def ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def pointglip(args, *cli: str, nproc: int = 1) -> subprocess.CompletedProcess:
    """Run a pointglip command (under torchrun for nproc > 1); raise with its last stderr line on failure."""
    if nproc > 1:
        torchrun = shutil.which("torchrun") or str(Path(sys.executable).with_name("torchrun"))
        cmd = [torchrun, "--standalone", "--nproc-per-node", str(nproc), "-m", "pointglip_data.cli.main", *cli]
    else:
        cmd = [sys.executable, "-m", "pointglip_data.cli.main", *cli]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode:
        lines = proc.stderr.strip().splitlines() or ["(no output)"]
        raise SystemExit(f"{' '.join(cmd[:6])} ... failed ({proc.returncode}): {lines[-1]}")
    return proc


def run_one(args, conv: Path, weights: Path, split: Path, run: Path) -> dict:
    from pointglip_data.detector.data import load_coco
    from pointglip_data.evaluate import evaluate

    cli = [
        "train",
        "--model",
        "hf-grounding-dino",
        "--weights",
        str(weights),
        "--train",
        str(split),
        "--val",
        str(conv / "coco_val.json"),
        "--images",
        str(conv),
        "--out",
        str(run),
        "--epochs",
        str(args.epochs),
        "--patience",
        str(args.patience),
        "--batch",
        str(args.batch),
        "--accumulate",
        str(args.accumulate),
        "--tune",
        args.tune,
        "--input",
        args.input,
        "--amp",
        args.amp,
        "--device",
        args.device,
        "--threads",
        str(args.threads),
        "--val-max-images",
        str(args.val_max_images),
        "--overwrite",
        "--json",
    ]
    if args.freeze:
        cli += ["--freeze", args.freeze]
    t0, cpu0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    summary = json.loads(pointglip(args, *cli, nproc=args.nproc).stdout)
    seconds, cpu1 = time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_CHILDREN)
    train_cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    dets = run / "val_detections.json"
    pointglip(
        args,
        "detect",
        "--backend",
        "hf-grounding-dino",
        "--weights",
        str(run / "best"),
        "--images",
        str(conv / "coco_val.json"),
        "--image-root",
        str(conv),
        "--out",
        str(dets),
        "--overwrite",
        "--quiet",
    )
    metrics = json.loads((run / "metrics.json").read_text())
    val = load_coco(conv / "coco_val.json", conv, check_files=False)
    ids = [val.category_id_by_name()[n] for n in metrics["classes"]]
    report = evaluate(conv / "coco_val.json", json.loads(dets.read_text()), allow_empty=True, categories=ids)
    epochs = metrics["epochs"]
    return {
        "split": split.name,
        "train_images": metrics["train_images"],
        "AP": report.stats[0],
        "AP50": report.stats[1],
        "AP75": report.stats[2],
        "best_epoch": summary["best_epoch"],
        "epochs_run": summary["epochs_run"],
        "stopped": summary["stopped"],
        "seconds": round(seconds, 1),
        "train_cpu_seconds": round(train_cpu, 1),  # every process of the run, start-up and validation included
        "epoch_train_seconds": float(np.median([e["train_seconds"] for e in epochs])),
        "epoch_val_seconds": float(np.median([e["val_seconds"] for e in epochs])),
        "steps_per_epoch": max(
            -(-metrics["train_images"] // (args.batch * args.accumulate)), metrics["config"]["min_steps_per_epoch"]
        ),
        "gpu_memory_mb": max((e.get("gpu_memory_mb", 0.0) for e in epochs), default=0.0) or None,
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024, 1),
        "config": metrics["config"],
    }


def summarize(results: dict, args) -> str:
    lines = [
        f"Grounding DINO fine-tuning, {args.nproc} process(es), amp {args.amp}, tune {args.tune}, batch {args.batch}"
        f" x accumulate {args.accumulate}, patience {args.patience}; machine {platform.node()},"
        f" {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at the end",
        "",
        "| split | train images | AP | AP50 | AP75 | best epoch / run | s per epoch (train + val) | steps / epoch"
        " | run CPU s | GPU MB | RSS MB |",
        "| --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for key in sorted(results, key=lambda k: (int(k.split("-")[0]), int(k.split("-")[1]))):
        r = results[key]
        lines.append(
            f"| {r['split']} | {r['train_images']} | {100 * r['AP']:.2f} | {100 * r['AP50']:.2f} | {100 * r['AP75']:.2f}"
            f" | {r['best_epoch']} / {r['epochs_run']} ({r['stopped']}) | {r['epoch_train_seconds']:.1f} +"
            f" {r['epoch_val_seconds']:.1f} | {r['steps_per_epoch']} | {r['train_cpu_seconds']}"
            f" | {r.get('gpu_memory_mb') or '-'} | {r.get('peak_rss_mb', '-')} |"
        )
    by_k: dict[int, list[float]] = {}
    for key, r in results.items():
        by_k.setdefault(int(key.split("-")[0]), []).append(100 * r["AP50"])
    lines += ["", "| K | AP50 % mean ± std over seeds |", "| ---: | --- |"]
    for k in sorted(by_k):
        v = np.array(by_k[k])
        lines.append(f"| {k} | {v.mean():.2f} ± {v.std(ddof=1) if len(v) > 1 else 0.0:.2f} (n={len(v)}) |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from experiments_detector import ensure_dataset, make_split_files

    args = parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    conv = ensure_dataset(args)
    weights = args.weights
    if args.tiny_random:
        from pointglip_data.detector.finetune.tiny import save_tiny_grounding_dino

        weights = args.work / "tiny-random-grounding-dino"
        if not (weights / "config.json").is_file():
            save_tiny_grounding_dino(weights, max_text_len=64)
    splits = make_split_files(conv, args.work, "instances", ints(args.shots), ints(args.seeds))
    store = args.work / "results.json"
    results = json.loads(store.read_text()) if store.is_file() else {}
    for (k, seed), split in sorted(splits.items()):
        key = f"{k}-{seed}"
        if key in results:
            continue
        results[key] = run_one(args, conv, weights, split, args.work / "runs" / f"{k}shot-seed{seed}")
        write_json(store, results)
        print(json.dumps({key: {n: results[key][n] for n in ("AP50", "best_epoch", "epoch_train_seconds")}}))
    table = summarize(results, args)
    (args.work / "results.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
