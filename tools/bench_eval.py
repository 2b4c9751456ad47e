#!/usr/bin/env python
"""Benchmark `pointglip_data.evaluate` against hotcoco, ultrafast-pycocotools, faster-coco-eval and pycocotools on
seeded synthetic COCO sets (and what ours costs with --analyze and --bootstrap 1000).

For each size (default 500, 5,000 and 20,000 images; 10 classes, ~15 ground-truth boxes and ~100 detections per
image, most detections jittered copies of ground truth) it writes gt.json and dets.json once, then runs each
evaluator --repeats times, every run in a fresh subprocess: the run loads both files and computes the 12 statistics
exactly as a user would (COCO(...) + loadRes + evaluate/accumulate/summarize for the peers); the runs of the
evaluators are interleaved, so that load from other jobs on a shared machine falls on all alike. Reported per evaluator:
the median wall time (and its CPU time), the median time after loading, and the peak resident memory of the
subprocess (its own VmHWM, so every evaluator is measured alone). Finally it checks that all agree on
the 12 statistics (max |difference|) and that our per-class AP equals pycocotools'.

    .venv/bin/python tools/bench_eval.py                          # all sizes, all evaluators, 3 repeats
    .venv/bin/python tools/bench_eval.py --sizes 500 --repeats 1  # a quick look
    .venv/bin/python tools/bench_eval.py --peers-max-images 5000  # skip the peers above 5,000 images
    .venv/bin/python tools/bench_eval.py --sizes 500,5000 --evaluators ours,hotcoco,ours+analyze
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PEERS = ("hotcoco", "ultrafast-pycocotools", "faster-coco-eval", "pycocotools")
# ours+analyze / ours+bootstrap: `evaluate(..., analyze=True)` / `bootstrap=1000`, the costs of those options.
EVALUATORS = ("ours", *PEERS, "ours+analyze", "ours+bootstrap")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="500,5000,20000", help="Image counts, comma list.")
    parser.add_argument("--repeats", type=int, default=3, help="Runs per evaluator and size (median reported).")
    parser.add_argument("--evaluators", default=",".join(EVALUATORS), help="Comma list of: " + ", ".join(EVALUATORS))
    parser.add_argument(
        "--peers-max-images",
        type=int,
        default=None,
        help="Run the peers (and ours+bootstrap) only up to this many images (ours runs always).",
    )
    parser.add_argument("--seed", type=int, default=0, help="Seed of the synthetic sets.")
    parser.add_argument("--work", type=Path, default=None, help="Folder for the generated files (default: a temp dir).")
    parser.add_argument("--json-out", type=Path, default=None, help="Also write every measurement as JSON here.")
    parser.add_argument(
        "--table-from",
        type=Path,
        default=None,
        help="Print the table of a previous --json-out file instead of measuring.",
    )
    parser.add_argument("--worker", choices=EVALUATORS, help=argparse.SUPPRESS)
    parser.add_argument("--gt", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--results", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        return _worker(args.worker, args.gt, args.results)

    if args.table_from:
        saved = json.loads(args.table_from.read_text())
        _print_table(saved["sizes"], saved.get("repeats", 3), saved["machine"])
        print(f"\ncommand: {saved['command']}")
        return 0

    sizes = [int(s) for s in args.sizes.split(",")]
    evaluators = [e.strip() for e in args.evaluators.split(",")]
    unknown = set(evaluators) - set(EVALUATORS)
    if unknown:
        parser.error(f"unknown evaluators: {', '.join(sorted(unknown))}")
    with tempfile.TemporaryDirectory(prefix="bench_eval_") as tmp:
        work = args.work or Path(tmp)
        rows = [_bench_size(n, evaluators, args, work) for n in sizes]
    _print_table(rows, args.repeats, _machine())
    if args.json_out:
        args.json_out.write_text(
            json.dumps(
                {"command": " ".join(sys.argv), "machine": _machine(), "repeats": args.repeats, "sizes": rows}, indent=2
            )
        )
    return 0


def _bench_size(num_images: int, evaluators: list[str], args: argparse.Namespace, work: Path) -> dict:
    import numpy as np
    import orjson

    from pointglip_data.evaluate.synthetic import SyntheticSpec, make_case

    folder = work / f"n{num_images}"
    folder.mkdir(parents=True, exist_ok=True)
    gt_path, res_path = folder / "gt.json", folder / "dets.json"
    gt, results = make_case(SyntheticSpec(num_images=num_images), np.random.default_rng(args.seed))
    gt_path.write_bytes(orjson.dumps(gt))
    res_path.write_bytes(orjson.dumps(results))
    row = {"images": num_images, "ground_truth": len(gt["annotations"]), "detections": len(results), "runs": {}}
    del gt, results
    names = [
        n
        for n in evaluators
        if n in ("ours", "ours+analyze") or args.peers_max_images is None or num_images <= args.peers_max_images
    ]
    # Interleaved (ours, peer, peer, ours, ...) so that a machine shared with other jobs loads every evaluator alike.
    for i in range(args.repeats):
        for name in names:
            run = _run_worker(name, gt_path, res_path)
            row["runs"].setdefault(name, []).append(run)
            print(
                f"[{num_images} images] {name} run {i + 1}/{args.repeats}: wall {run['wall_s']:.2f} s, "
                f"CPU {run['cpu_s']:.2f} s, peak RSS {run['peak_rss_mb']:.0f} MB",
                file=sys.stderr,
                flush=True,
            )
    row["agreement"] = _agreement(row["runs"])
    return row


def _run_worker(name: str, gt_path: Path, res_path: Path) -> dict:
    """One measurement in a fresh interpreter; peak RSS from the kernel's accounting of that child alone."""
    cmd = [sys.executable, __file__, "--worker", name, "--gt", str(gt_path), "--results", str(res_path)]
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)  # reaped here, so Popen must not wait again
        if proc.returncode != 0:
            err.seek(0)
            raise RuntimeError(f"{name} failed ({proc.returncode}): {err.read().decode().strip()[-2000:]}")
        out.seek(0)
        result = json.loads(out.read())
    # The worker's own high-water mark (VmHWM). ru_maxrss from wait4 is not used: Linux carries the parent's peak
    # RSS over fork + exec into the child's, so every evaluator smaller than this process (which built the data set)
    # would read as this process's size.
    result["peak_rss_mb"] = result.pop("vm_hwm_kb", usage.ru_maxrss) / 1024
    return result


def _worker(name: str, gt_path: Path, res_path: Path) -> int:
    import contextlib
    import io

    import numpy as np

    ours = name.startswith("ours")
    if ours:
        from pointglip_data.evaluate import evaluate, load_detections, load_ground_truth
    elif name == "pycocotools":
        from pycocotools.coco import COCO
        from pycocotools.cocoeval import COCOeval as Evaluator
    elif name == "hotcoco":
        from hotcoco import COCO
        from hotcoco import COCOeval as Evaluator
    elif name == "ultrafast-pycocotools":
        from ultrafast_pycocotools import COCO
        from ultrafast_pycocotools import COCOeval as Evaluator
    else:
        from faster_coco_eval import COCO
        from faster_coco_eval import COCOeval_faster as Evaluator
    wall0, cpu0 = time.perf_counter(), time.process_time()
    with contextlib.redirect_stdout(io.StringIO()):
        if ours:
            truth = load_ground_truth(gt_path)
            dets = load_detections(res_path, truth)
            loaded = time.perf_counter()
            report = evaluate(
                truth, dets, analyze=name == "ours+analyze", bootstrap=1000 if name == "ours+bootstrap" else None
            )
            stats = list(report.stats)
            precision = report.precision
        else:
            coco_gt = COCO(str(gt_path))
            coco_dt = coco_gt.loadRes(str(res_path))
            loaded = time.perf_counter()
            e = Evaluator(coco_gt, coco_dt, "bbox")
            e.evaluate()
            e.accumulate()
            e.summarize()
            stats = [float(v) for v in e.stats]
            curves = e.eval
            precision = None if not curves or "precision" not in curves else np.asarray(curves["precision"])
    wall1, cpu1 = time.perf_counter(), time.process_time()
    per_class = None
    if precision is not None:
        s = precision[:, :, :, 0, -1]  # per-class AP as pycocotools users compute it
        per_class = [
            float(np.mean(s[:, :, k][s[:, :, k] > -1])) if (s[:, :, k] > -1).any() else -1.0 for k in range(s.shape[2])
        ]
    print(
        json.dumps(
            {
                "vm_hwm_kb": _vm_hwm_kb(),
                "wall_s": wall1 - wall0,
                "cpu_s": cpu1 - cpu0,
                "eval_s": wall1 - loaded,
                "load_s": loaded - wall0,
                "stats": stats,
                "per_class_ap": per_class,
            }
        )
    )
    return 0


def _vm_hwm_kb() -> int:
    """This process's peak resident set (VmHWM, KiB) from /proc/self/status."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    raise RuntimeError("no VmHWM in /proc/self/status")


def _agreement(runs: dict[str, list[dict]]) -> dict:
    out = {}
    if "ours" not in runs:
        return out
    ours = runs["ours"][0]
    for peer in (*PEERS, "ours+analyze", "ours+bootstrap"):
        if peer in runs:
            theirs = runs[peer][0]
            both = ours["per_class_ap"] is not None and theirs["per_class_ap"] is not None
            out[peer] = {
                "max_abs_diff_stats": max(abs(a - b) for a, b in zip(ours["stats"], theirs["stats"])),
                "max_abs_diff_per_class_ap": max(
                    abs(a - b) for a, b in zip(ours["per_class_ap"], theirs["per_class_ap"])
                )
                if both
                else None,
            }
    return out


def _median(runs: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def _print_table(rows: list[dict], repeats: int, machine: str) -> None:
    print(f"\nmedian of {repeats} runs, each in a fresh process; machine: {machine}\n")
    print(
        "| images | GT boxes | detections | evaluator | wall s | CPU s | after load s | peak RSS MB "
        "| ours faster by (wall) | (CPU) |"
    )
    print("|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|")
    for row in rows:
        ours = row["runs"].get("ours")
        for name, runs in row["runs"].items():
            wall, cpu = _median(runs, "wall_s"), _median(runs, "cpu_s")
            ratios = (
                ("", "")
                if name == "ours" or not ours
                else (f"{wall / _median(ours, 'wall_s'):.1f}x", f"{cpu / _median(ours, 'cpu_s'):.1f}x")
            )
            print(
                f"| {row['images']:,} | {row['ground_truth']:,} | {row['detections']:,} | {name} | {wall:.2f} "
                f"| {cpu:.2f} | {_median(runs, 'eval_s'):.2f} | {max(r['peak_rss_mb'] for r in runs):.0f} "
                f"| {ratios[0]} | {ratios[1]} |"
            )
    print("\nagreement with ours (max |difference| over the 12 statistics; over per-class AP):")
    for row in rows:
        for peer, diff in row["agreement"].items():
            pc = diff["max_abs_diff_per_class_ap"]
            print(
                f"  {row['images']:,} images, {peer}: stats {diff['max_abs_diff_stats']:.3g}, "
                f"per-class AP {'n/a (no precision array)' if pc is None else f'{pc:.3g}'}"
            )


def _machine() -> str:
    import platform

    import numpy as np

    return f"{os.cpu_count()} CPUs, {platform.processor() or platform.machine()}, Python {platform.python_version()}, numpy {np.__version__}"


if __name__ == "__main__":
    sys.exit(main())
