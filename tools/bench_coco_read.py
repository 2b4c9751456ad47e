"""Reading a COCO ground-truth file: the shared reader (`pointglip_data.coco.load_dataset`: orjson, validation of
every field, id indexes) side by side with plain `json.load` (what TFA's and GLIP's scripts do, no validation) in
one process, on a nuScenes-shaped file written by tools/fewshot_nuscenes_like_coco.py.

Each job runs `--repeats` times, the jobs interleaved; the table gives the median CPU seconds of the process
(time.process_time, which unlike wall time does not grow when other jobs share the machine) and the ratio
json.load / job. The garbage collector stays on, as in a user's process, and every timing ends with a small
allocation so that the collector pass the parsed objects cause is counted to the job that made them.

    .venv/bin/python tools/bench_coco_read.py --keyframes 8000 --repeats 5
"""

from __future__ import annotations

import argparse
import gc
import importlib.util
import json
import os
import statistics
import sys
import time
from pathlib import Path


def _generator():
    path = Path(__file__).with_name("fewshot_nuscenes_like_coco.py")
    spec = importlib.util.spec_from_file_location("fewshot_nuscenes_like_coco", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.nuscenes_like_coco


def _cpu(fn) -> float:
    gc.collect()
    start = time.process_time()
    value = fn()
    _ = [[i] for i in range(5000)]  # triggers the collector pass the new objects are due (counted here)
    cpu = time.process_time() - start
    del value
    gc.collect()
    return cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--keyframes", type=int, default=8000, help="x 6 cameras = images (8000: 48k images, 99 MB)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--work", type=Path, default=Path("/tmp/bench_coco_read"))
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import orjson

    from pointglip_data.coco import load_dataset
    from pointglip_data.fewshot import load_coco
    from pointglip_data.io.jsonio import write_json

    path = args.work / f"coco_{args.keyframes}.json"
    if not path.is_file():
        write_json(path, _generator()(args.keyframes), indent=False)
    data = load_dataset(path)
    print(
        f"{path}: {path.stat().st_size / 1e6:.0f} MB, {data.num_images:,} images, {data.num_annotations:,} boxes; "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    del data

    def json_load():
        with open(path, "rb") as f:
            return json.load(f)

    jobs = {
        "json.load (no validation)": json_load,
        "orjson.loads (no validation)": lambda: orjson.loads(path.read_bytes()),
        "coco.load_dataset (evaluate, detector: columns)": lambda: load_dataset(path),
        "coco.load_dataset keep_records (+ records, sha256)": lambda: load_dataset(path, keep_records=True),
        "fewshot.load_coco (+ id-ordered record view)": lambda: load_coco(path),
    }
    times: dict[str, list[float]] = {k: [] for k in jobs}
    for _ in range(args.repeats):
        for label, fn in jobs.items():
            times[label].append(_cpu(fn))
    base = statistics.median(times["json.load (no validation)"])
    print(f"| job | CPU s (median of {args.repeats}) | min | json.load / job |")
    print("|---|---:|---:|---:|")
    for label, ts in times.items():
        med = statistics.median(ts)
        print(f"| {label} | {med:.2f} | {min(ts):.2f} | {base / med:.2f}x |")
    print(f"load average after: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
