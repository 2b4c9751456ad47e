"""evaluate3d --task tracking against the official devkit's TrackingEval, process against process in one run.

    .venv/bin/python tools/make_detection_bench_data.py --out /tmp/trk-bench-5 --scenes 5 --preds-per-sample 60
    .venv/bin/python tools/bench_track_eval.py /tmp/trk-bench-5 [/tmp/trk-bench-150 --ours-only /tmp/trk-bench-150]

For each dataroot (tables from make_detection_bench_data.py: scenes of the official `val` split with moving objects),
`pointglip track` turns its results.json (detections) into tracks.json (the tracker's time per keyframe is printed);
then each evaluator runs in a fresh process on the official `val` split: ours is
`pointglip_data.evaluate3d.tracking.evaluate_tracking` (tables, tracks file, evaluation; no plots), the devkit's is
`TrackingEval(...).main(render_curves=False)` (tests/interop/devkit_tracking_eval.py, motmetrics 1.4.0). CPU seconds
are each process's own (from before the imports), wall seconds likewise. The two metrics summaries are compared
number by number (the largest difference is printed).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEVKIT_PY = os.environ.get("POINTGLIP_DEVKIT_PYTHON") or str(ROOT / ".venv-devkit" / "bin" / "python")
DRIVER = ROOT / "tests" / "interop" / "devkit_tracking_eval.py"
VERSION = "v1.0-trainval"
SPLIT = "val"

OURS = """
import time, resource, json, sys
cpu0, wall0 = time.process_time(), time.perf_counter()
from pointglip_data.evaluate3d.tracking import evaluate_tracking
ev = evaluate_tracking(sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4])
open(sys.argv[5], "w").write(json.dumps(ev.summary(), indent=2))
print(json.dumps({"cpu_s": time.process_time() - cpu0, "wall_s": time.perf_counter() - wall0,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "eval_time_s": ev.eval_time}))
"""


def run(cmd: list[str], what: str) -> dict:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode:
        raise SystemExit(f"{what} failed: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def max_diff(a, b) -> float:
    if isinstance(a, dict):
        return max([max_diff(a[k], b[k]) for k in a if k != "eval_time"] or [0.0])
    if isinstance(a, list):
        return max([max_diff(x, y) for x, y in zip(a, b)] or [0.0])
    if isinstance(a, (int, float)) and not isinstance(a, bool):
        if isinstance(a, float) and math.isnan(a):
            return 0.0 if math.isnan(b) else math.inf
        return abs(a - b)
    return 0.0 if a == b else math.inf


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", type=Path, help="dataroots from tools/make_detection_bench_data.py")
    ap.add_argument("--ours-only", nargs="*", type=Path, default=[], help="dataroots to run with ours alone")
    args = ap.parse_args()
    rows = []
    print(f"load average before: {os.getloadavg()}", flush=True)
    for data in args.data:
        tracks = data / "tracks.json"
        track = run(
            [sys.executable, "-m", "pointglip_data", "track", str(data), "-V", VERSION, "--detections",
             str(data / "results.json"), "--out", str(tracks), "--split", SPLIT, "--overwrite", "--json"],
            "pointglip track",
        )  # fmt: skip
        with tempfile.TemporaryDirectory() as tmp:
            ours = run([sys.executable, "-c", OURS, str(data), VERSION, str(tracks), SPLIT, f"{tmp}/ours.json"], "ours")
            row = {"data": str(data), "samples": track["samples"], "boxes": track["boxes"], "tracks": track["tracks"]}
            row.update(tracker_ms_per_keyframe=1000 * track["track_seconds"] / track["samples"], ours=ours)
            if data not in args.ours_only:
                jobs = Path(tmp) / "jobs.json"
                jobs.write_text(json.dumps([{"results": str(tracks), "split": SPLIT, "out": f"{tmp}/devkit"}]))
                dk = run([DEVKIT_PY, str(DRIVER), str(data), VERSION, str(jobs)], "devkit")
                theirs = json.loads((Path(tmp) / "devkit" / "metrics_summary.json").read_text())
                mine = json.loads((Path(tmp) / "ours.json").read_text())
                row.update(
                    devkit=dk,
                    cpu_ratio=dk["cpu_s"] / ours["cpu_s"],
                    wall_ratio=dk["wall_s"] / ours["wall_s"],
                    max_abs_diff=max_diff(theirs, mine),
                    amota=mine["amota"],
                )
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"load average after: {os.getloadavg()}")
    print()
    print(
        "| samples | tracked boxes | tracker ms/keyframe | ours CPU s | devkit CPU s | CPU ratio | wall ratio | max |diff| |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        d = r.get("devkit")
        dk = (
            f"{d['cpu_s']:.1f} | {r['cpu_ratio']:.1f}x | {r['wall_ratio']:.1f}x | {r['max_abs_diff']:.1e}"
            if d
            else "- | - | - | -"
        )
        print(
            f"| {r['samples']:,} | {r['boxes']:,} | {r['tracker_ms_per_keyframe']:.3f} | {r['ours']['cpu_s']:.2f} | {dk} |"
        )


if __name__ == "__main__":
    main()
