"""What the built-in detector's trained weights depend on: the same `pointglip train` command run in fresh processes
under different machine settings, each run's last.pt compared tensor for tensor with the first run's.

Variants: the same settings twice (must be equal: training is deterministic on one machine), another torch thread
count (`--threads`; train's default is 1 on machines with 2 cores or fewer and more elsewhere), and the CPU kernels
torch and oneDNN pick for the instruction set (`ATEN_CPU_CAPABILITY`, `ONEDNN_MAX_CPU_ISA` cap them, so one machine
can stand in for an older CPU). The README's "Numbers" paragraph quotes this script's table.

    python tools/check_train_reproducibility.py --work /tmp/repro --epochs 2

Without --train/--val/--images it makes its own small data first (synth 2 scenes x 4 keyframes, convert at 0.25).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path


def make_data(work: Path) -> tuple[Path, Path, Path]:
    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.synth import SynthConfig, generate

    root, conv = work / "data", work / "conv"
    if not (conv / "coco_val.json").is_file():
        generate(SynthConfig(scenes=2, samples_per_scene=4, sweeps=False, camera_images=False), root)
        convert_dataset(root, "v1.0-synth", conv, ConvertConfig(scale=0.25, classes="detection"))
    return conv / "coco_train.json", conv / "coco_val.json", conv


def train_once(args: argparse.Namespace, data: tuple[Path, Path, Path], out: Path, threads: int, env: dict) -> float:
    train, val, images = data
    cmd = [sys.executable, "-m", "pointglip_data", "train", "--train", str(train), "--val", str(val),
           "--images", str(images), "--out", str(out), "--epochs", str(args.epochs), "--val-max-images", "0",
           "--threads", str(threads), "--overwrite", "-q"]  # fmt: skip
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env={**os.environ, **env})
    return time.perf_counter() - t0


def compare(a: Path, b: Path) -> tuple[bool, float, int, int]:
    """(equal tensor for tensor, largest absolute difference, tensors that differ, tensors)."""
    import torch

    from pointglip_data.detector.checkpoint import load_checkpoint

    sa, sb = load_checkpoint(a)["model_state"], load_checkpoint(b)["model_state"]
    differ = [k for k in sa if not torch.equal(sa[k], sb[k])]
    largest = max((float((sa[k].double() - sb[k].double()).abs().max()) for k in differ), default=0.0)
    return not differ, largest, len(differ), len(sa)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", type=Path, required=True)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--train", type=Path)
    parser.add_argument("--val", type=Path)
    parser.add_argument("--images", type=Path)
    args = parser.parse_args()
    import torch

    args.work.mkdir(parents=True, exist_ok=True)
    data = (args.train, args.val, args.images) if args.train else make_data(args.work)
    variants = [
        ("--threads 1", 1, {}),
        ("--threads 1, again", 1, {}),
        ("--threads 2", 2, {}),
        ("--threads 1, ATEN_CPU_CAPABILITY=avx2", 1, {"ATEN_CPU_CAPABILITY": "avx2"}),
        ("--threads 1, ATEN_CPU_CAPABILITY=default", 1, {"ATEN_CPU_CAPABILITY": "default"}),
        ("--threads 1, ONEDNN_MAX_CPU_ISA=AVX2", 1, {"ONEDNN_MAX_CPU_ISA": "AVX2"}),
    ]
    print(f"torch {torch.__version__}, CPU capability {torch.backends.cpu.get_cpu_capability()}, "
          f"{os.cpu_count()} CPUs, {args.epochs} epochs")  # fmt: skip
    print("| variant | seconds | weights vs the first run | largest difference |")
    print("|---|---:|---|---:|")
    first = None
    for k, (label, threads, env) in enumerate(variants):
        out = args.work / f"run{k}"
        seconds = train_once(args, data, out, threads, env)
        if first is None:
            first = out / "last.pt"
            print(f"| {label} | {seconds:.0f} | (reference) | |")
            continue
        equal, largest, n_differ, n = compare(first, out / "last.pt")
        verdict = "equal, tensor for tensor" if equal else f"{n_differ} of {n} tensors differ"
        print(f"| {label} | {seconds:.0f} | {verdict} | {largest:.3g} |", flush=True)


if __name__ == "__main__":
    main()
