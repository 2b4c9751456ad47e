"""Run the official devkit's TrackingEval (tracking_nips_2019) in .venv-devkit and keep its metrics files.

usage: devkit_tracking_eval.py DATAROOT VERSION JOBS.json
JOBS.json is a list of {"results": path, "split": name, "out": folder}; for each, TrackingEval(...).main() writes
out/metrics_summary.json and out/metrics_details.json (the devkit's own files). The devkit needs pandas and
motmetrics (1.4.0: its own pin, <= 1.1.3, does not import on Python 3.10+). The last stdout line is JSON with this
process's CPU and wall seconds, which tools/bench_evaluate3d.py reads.
"""

import json
import resource
import sys
import time

cpu0 = time.process_time()
wall0 = time.perf_counter()

from nuscenes.eval.common.config import config_factory  # noqa: E402
from nuscenes.eval.tracking.evaluate import TrackingEval  # noqa: E402

dataroot, version, jobs_path = sys.argv[1:4]
with open(jobs_path) as f:
    jobs = json.load(f)
for job in jobs:
    ev = TrackingEval(
        config_factory("tracking_nips_2019"),
        job["results"],
        job["split"],
        job["out"],
        version,
        dataroot,
        verbose=False,
    )
    ev.main(render_curves=False)
print(
    json.dumps(
        {
            "cpu_s": time.process_time() - cpu0,
            "wall_s": time.perf_counter() - wall0,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        }
    )
)
