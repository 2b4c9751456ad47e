"""Wall and CPU time of `pointglip train` (the built-in detector) per torch thread count, interleaved repeats.

Each run is a fresh process (torch's thread pool is per process), so the thread counts do not share warm-up. CPU
time is the children's user + system time (resource.getrusage); the load average before and after each run says how
much else ran on the machine. Used to choose train's default `--threads` (docs/detector.md, docs/benchmarks.md).

    python tools/bench_train_threads.py --train demo/splits/instances_10shot_seed0.json \
        --val demo/converted/coco_val.json --images demo/converted --threads 1 2 --repeats 2 --epochs 2
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def one_run(args: argparse.Namespace, threads: int, out: Path) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "pointglip_data.cli.main",
        "train",
        "--train",
        str(args.train),
        "--val",
        str(args.val),
        "--images",
        str(args.images),
        "--out",
        str(out),
        "--epochs",
        str(args.epochs),
        "--val-max-images",
        str(args.val_max_images),
        "--threads",
        str(threads),
        "--overwrite",
        "--json",
    ]
    load0 = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise SystemExit(f"train failed ({proc.returncode}): {proc.stderr.strip().splitlines()[-1]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    metrics = json.loads((out / "metrics.json").read_text())
    train_s = sum(r["train_seconds"] for r in metrics["epochs"])
    return {
        "threads": threads,
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "train_loop_s": round(train_s, 1),
        "load_before": round(load0, 2),
        "load_after": round(os.getloadavg()[0], 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", type=Path, required=True)
    parser.add_argument("--val", type=Path, required=True)
    parser.add_argument("--images", type=Path, required=True)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2, 0], help="0: train's default")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--val-max-images", type=int, default=24)
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for threads in args.threads:  # interleaved, so a change in load hits every setting alike
                row = {"repeat": rep, **one_run(args, threads, Path(tmp) / f"t{threads}")}
                print(json.dumps(row), flush=True)
                rows.append(row)
    print(f"\ncores visible: {len(os.sched_getaffinity(0))}; {args.epochs} epochs per run")
    print("| --threads | wall s (runs) | CPU s (runs) | training loop s | load avg before -> after |")
    print("| ---: | --- | --- | --- | --- |")
    for threads in args.threads:
        rs = [r for r in rows if r["threads"] == threads]
        fmt = lambda key: ", ".join(str(r[key]) for r in rs)
        loads = ", ".join(f"{r['load_before']} -> {r['load_after']}" for r in rs)
        print(f"| {threads} | {fmt('wall_s')} | {fmt('cpu_s')} | {fmt('train_loop_s')} | {loads} |")


if __name__ == "__main__":
    main()
