"""Run the official devkit's DetectionEval (detection_cvpr_2019) in .venv-devkit and keep its metrics files.

usage: devkit_detection_eval.py DATAROOT VERSION JOBS.json
JOBS.json is a list of {"results": path, "split": name, "out": folder}; for each, DetectionEval(...).main() writes
out/metrics_summary.json and out/metrics_details.json (the devkit's own files). The last stdout line is JSON with
this process's CPU seconds (all, and loading the tables) and peak RSS, which tools/bench_evaluate3d.py reads.
"""

import json
import resource
import sys
import time

cpu0 = time.process_time()
wall0 = time.perf_counter()

from nuscenes import NuScenes  # noqa: E402
from nuscenes.eval.detection.config import config_factory  # noqa: E402
from nuscenes.eval.detection.evaluate import DetectionEval  # noqa: E402

dataroot, version, jobs_path = sys.argv[1:4]
with open(jobs_path) as f:
    jobs = json.load(f)
nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
cpu_loaded = time.process_time()
for job in jobs:
    ev = DetectionEval(
        nusc, config_factory("detection_cvpr_2019"), job["results"], job["split"], output_dir=job["out"], verbose=False
    )
    ev.main(plot_examples=0, render_curves=False)
print(
    json.dumps(
        {
            "cpu_s": time.process_time() - cpu0,
            "cpu_tables_s": cpu_loaded - cpu0,
            "wall_s": time.perf_counter() - wall0,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
    )
)
