"""evaluate3d against the official devkit's DetectionEval, side by side in one run: CPU time, wall time, peak RSS.

    .venv/bin/python tools/make_detection_bench_data.py --out /tmp/det-bench-15 --scenes 15
    .venv/bin/python tools/bench_evaluate3d.py /tmp/det-bench-15 [/tmp/det-bench-150 --ours-only /tmp/det-bench-150]

Each evaluator runs in a fresh process on the same dataroot (tables written by make_detection_bench_data.py) and
results file, on the official `val` split: ours is `pointglip_data.evaluate3d.evaluate3d` (tables, results file,
evaluation; no plots), the devkit's is `NuScenes(...)` + `DetectionEval(...).main(plot_examples=0,
render_curves=False)` (tests/interop/devkit_detection_eval.py), so both read the same JSON files and do the whole
job. CPU seconds are each process's own (time.process_time from before the imports), peak RSS its ru_maxrss. The
two metrics summaries are compared number by number (the largest difference is printed). Datasets named with
--ours-only are run with ours alone (the devkit takes too long there on this machine).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEVKIT_PY = os.environ.get("POINTGLIP_DEVKIT_PYTHON") or str(ROOT / ".venv-devkit" / "bin" / "python")
DRIVER = ROOT / "tests" / "interop" / "devkit_detection_eval.py"
VERSION = "v1.0-trainval"
SPLIT = "val"

OURS = """
import time, resource, json, sys
cpu0, wall0 = time.process_time(), time.perf_counter()
from pointglip_data.evaluate3d import evaluate3d
ev = evaluate3d(sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4])
open(sys.argv[5], "w").write(json.dumps(ev.summary(), indent=2))
print(json.dumps({"cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "eval_time_s": ev.metrics.eval_time}))
"""


def run_ours(data: Path, out: Path) -> dict:
    cmd = [sys.executable, "-c", OURS, str(data), VERSION, str(data / "results.json"), SPLIT, str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode:
        raise SystemExit(f"ours failed on {data}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_devkit(data: Path, out_dir: Path) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = out_dir.parent / "jobs.json"
    jobs.write_text(json.dumps([{"results": str(data / "results.json"), "split": SPLIT, "out": str(out_dir)}]))
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(
        [DEVKIT_PY, str(DRIVER), str(data), VERSION, str(jobs)], capture_output=True, text=True, env=env, check=False
    )
    if proc.returncode:
        raise SystemExit(f"devkit failed on {data}: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def max_diff(a, b) -> float:
    if isinstance(a, dict):
        return max([max_diff(a[k], b[k]) for k in a if k != "eval_time"] or [0.0])
    if isinstance(a, list):
        return max([max_diff(x, y) for x, y in zip(a, b)] or [0.0])
    if isinstance(a, float):
        return 0.0 if (a != a and b != b) else abs(a - b)
    return 0.0 if a == b else float("inf")


def sizes(data: Path) -> dict:
    """Samples and predictions, counted without parsing the results file (the generator writes one
    "sample_token" key per box): this process stays small."""
    samples = len(json.loads((data / VERSION / "sample.json").read_text()))
    key, boxes, tail = b'"sample_token"', 0, b""
    with open(data / "results.json", "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 24), b""):
            text = tail + chunk  # a key cut by the chunk boundary is counted once, in the joined text
            boxes += text.count(key) - tail.count(key)
            tail = text[-(len(key) - 1) :]
    return {"samples": samples, "predictions": boxes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", type=Path, help="dataroots from tools/make_detection_bench_data.py")
    ap.add_argument("--ours-only", nargs="*", type=Path, default=[], help="dataroots to run with ours alone")
    args = ap.parse_args()
    rows = []
    print(f"load average before: {os.getloadavg()}", flush=True)
    for data in args.data:
        n = sizes(data)
        with tempfile.TemporaryDirectory() as tmp:
            ours = run_ours(data, Path(tmp) / "ours.json")
            row = {"data": str(data), **n, "ours": ours}
            if data not in args.ours_only:
                dk = run_devkit(data, Path(tmp) / "devkit")
                theirs = json.loads((Path(tmp) / "devkit" / "metrics_summary.json").read_text())
                mine = json.loads((Path(tmp) / "ours.json").read_text())
                row.update(
                    devkit=dk,
                    cpu_ratio=dk["cpu_s"] / ours["cpu_s"],
                    rss_ratio=dk["peak_rss_mb"] / ours["peak_rss_mb"],
                    max_abs_diff=max_diff(theirs, mine),
                    mean_ap=mine["mean_ap"],
                    nd_score=mine["nd_score"],
                )
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"load average after: {os.getloadavg()}")
    print()
    print(
        "| samples | predictions | ours CPU s | ours peak RSS MB | devkit CPU s | devkit peak RSS MB | CPU ratio | max |diff| |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        o, d = r["ours"], r.get("devkit")
        dk = (
            f"{d['cpu_s']:.1f} | {d['peak_rss_mb']:.0f} | {r['cpu_ratio']:.1f}x | {r['max_abs_diff']:.1e}"
            if d
            else "- | - | - | -"
        )
        print(f"| {r['samples']:,} | {r['predictions']:,} | {o['cpu_s']:.2f} | {o['peak_rss_mb']:.0f} | {dk} |")


if __name__ == "__main__":
    main()
