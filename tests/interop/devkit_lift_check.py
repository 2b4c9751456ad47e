"""Run in the nuscenes-devkit venv (lift's interop script): load a results file with the devkit's load_prediction
and score it with DetectionEval (detection_cvpr_2019). Prints one JSON line: the number of boxes load_prediction
read, the file's meta and the devkit's metrics summary (mean_ap, nd_score, label_aps, tp_errors, ...).

    .venv-devkit/bin/python tests/interop/devkit_lift_check.py DATAROOT VERSION RESULTS SPLIT OUTDIR
"""

import json
import sys

import matplotlib

matplotlib.use("Agg")

from nuscenes import NuScenes
from nuscenes.eval.common.config import config_factory
from nuscenes.eval.common.loaders import load_prediction
from nuscenes.eval.detection.data_classes import DetectionBox
from nuscenes.eval.detection.evaluate import DetectionEval


def main() -> None:
    dataroot, version, results, split, outdir = sys.argv[1:6]
    cfg = config_factory("detection_cvpr_2019")
    boxes, meta = load_prediction(results, cfg.max_boxes_per_sample, DetectionBox, verbose=False)
    nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    ev = DetectionEval(nusc, cfg, results, eval_set=split, output_dir=outdir, verbose=False)
    summary = ev.main(plot_examples=0, render_curves=False)
    n = sum(len(boxes.boxes[t]) for t in boxes.sample_tokens)
    print(json.dumps({"loaded_boxes": n, "meta": meta, "summary": summary}))


if __name__ == "__main__":
    main()
