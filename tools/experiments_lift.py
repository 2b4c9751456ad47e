"""Experiments of `pointglip lift` scored with `pointglip evaluate3d` (results go to docs/lift.md and benchmarks.md).

    .venv/bin/python tools/experiments_lift.py --work /tmp/lift-exp                     # everything
    .venv/bin/python tools/experiments_lift.py --work /tmp/lift-exp --only oracle,real --epochs 12

Runs:
- oracle:    convert's own ground-truth 2D boxes of val lifted (score 1) on the detector experiments' synthetic
             dataset (tools/experiments_detector.py: 10 scenes x 10 keyframes, seed 0, --scale 0.25, no sweeps),
             and on a 2 x 10 synthetic dataset with sweeps (velocity measured); per class;
- ablations: the oracle again without ground removal, without clustering, without size priors, without the
             cross-camera merge, and the baseline (median frustum depth + class-prior box, no clustering);
- real:      oracle and ablations on the real fixture's mini_val keyframe (priors from mini_train's box3d);
- imports:   oracle and ablations on the real Argoverse 2 sweeps and the real KITTI frame (shared/fixtures/av2-real,
             kitti-real) after `pointglip import`, converted as the real fixture (--scale 0.5, detection classes);
             priors: nuScenes' per-class mean sizes (neither fixture has a training split of its own);
- ground:    a candidate fix measured, not a lift setting: the RANSAC ground plane fitted on the points within 25 m
             of the ego only (lift fits the whole cloud), against the whole-cloud fit, for lift's seeds 0-2, on the
             imports, both synthetic sets and the real nuScenes keyframe;
- detector:  the built-in detector trained on the experiments tool's 10-shot split (instances, seed 0; --epochs at
             most, patience 8), its val detections scored in 2D (AP50) and lifted and scored in 3D (mAP, NDS).
Every score is evaluate3d's (identical to the devkit's DetectionEval, detection_cvpr_2019). Each finished run is
kept in WORK/results.json (a rerun skips it); the Markdown tables are printed and written to WORK/results.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from pointglip_data.evaluate3d import DETECTION_NAMES, evaluate3d
from pointglip_data.io.jsonio import write_json
from pointglip_data.lift import LiftConfig, lift_dataset

REAL = ROOT.parent / "shared" / "fixtures" / "nuscenes-real"
IMPORTS = {  # name: (fixture, version, split lifted and scored)
    "av2": (ROOT.parent / "shared" / "fixtures" / "av2-real", "v1.0-av2", "av2_val"),
    "kitti": (ROOT.parent / "shared" / "fixtures" / "kitti-real", "v1.0-kitti", "kitti_training"),
}
# nuScenes' per-class mean sizes (w, l, h; the synthetic categories'), the priors on data without a training split
PRIOR_CATEGORY = {
    "car": "vehicle.car", "truck": "vehicle.truck", "bus": "vehicle.bus.rigid", "trailer": "vehicle.trailer",
    "construction_vehicle": "vehicle.construction", "pedestrian": "human.pedestrian.adult",
    "motorcycle": "vehicle.motorcycle", "bicycle": "vehicle.bicycle", "traffic_cone": "movable_object.trafficcone",
    "barrier": "movable_object.barrier",
}  # fmt: skip
VARIANTS = {
    "lift": {},
    "no ground removal": {"ground_removal": False},
    "no clustering": {"clustering": False},
    "no size priors": {"size_priors": False},
    "no cross-camera merge": {"merge": False},
    "baseline (median depth + prior box)": {"method": "baseline"},
}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True)
    p.add_argument("--only", default="oracle,ablations,real,imports,detector")
    p.add_argument("--epochs", type=int, default=30, help="detector: maximum epochs (early stopping, patience 8)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--workers", type=int, default=1, help="lift processes")
    return p.parse_args(argv)


def oracle_detections(coco_path: Path, out: Path) -> Path:
    coco = json.loads(coco_path.read_text())
    dets = [
        {"image_id": a["image_id"], "category_id": a["category_id"], "bbox": a["bbox"], "score": 1.0}
        for a in coco["annotations"]
    ]
    out.write_text(json.dumps(dets))
    return out


def lift_and_score(
    root, version, conv, dets, split, eval_split, out: Path, config: LiftConfig, workers=1, size_priors=None
) -> dict:
    t0 = time.perf_counter()
    summary = lift_dataset(
        root, version, conv, dets, out, config, split=split, workers=workers, overwrite=True, size_priors=size_priors
    )
    seconds = time.perf_counter() - t0
    ev = evaluate3d(root, version, out, eval_split)
    s = ev.summary()
    return {
        "mAP": s["mean_ap"],
        "NDS": s["nd_score"],
        "tp_errors": s["tp_errors"],
        "per_class_AP": {c: s["mean_dist_aps"][c] for c in DETECTION_NAMES},
        "per_class_tp": s["label_tp_errors"],
        "gt_per_class": ev.gt_per_class,
        "boxes": summary["boxes"],
        "detections": summary["detections"],
        "from_prior": summary["from_prior"],
        "merged": summary["merged"],
        "capped": summary["capped"],
        "lift_seconds": round(seconds, 1),
        "keyframes": summary["keyframes"],
        "priors": summary["size_priors"]["source"],
    }


def experiments_dataset(args) -> Path:
    """The detector experiments' dataset (same settings, same folder layout under --work)."""
    import experiments_detector as ed

    dargs = ed.parse_args(["--work", str(args.work / "detector")])
    return ed.ensure_dataset(dargs)


def sweeps_dataset(args) -> tuple[Path, Path]:
    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.synth import SynthConfig, generate

    data, conv = args.work / "sweeps" / "data", args.work / "sweeps" / "conv"
    if not (conv / "manifest.json").exists():
        if not (data / "v1.0-synth").is_dir():
            generate(SynthConfig(scenes=2, samples_per_scene=10, camera_images=False), data)
        convert_dataset(data, "v1.0-synth", conv, ConvertConfig(scale=0.25, classes="detection"))
    return data, conv


def real_convert(args) -> Path:
    from pointglip_data.convert import ConvertConfig, convert_dataset

    conv = args.work / "real" / "conv"
    if not (conv / "manifest.json").exists():
        convert_dataset(REAL, "v1.0-mini", conv, ConvertConfig(scale=0.5, classes="detection"))
    return conv


def imported(args, name: str) -> tuple[Path, Path, Path]:
    """(dataroot, convert folder, priors file) of an imported fixture, made once under WORK/imports/NAME."""
    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.importers import import_av2, import_kitti
    from pointglip_data.synth.categories import CATEGORY_BY_NAME

    src, version, _ = IMPORTS[name]
    base = args.work / "imports" / name
    data, conv, priors = base / "data", base / "conv", base / "priors.json"
    if not (data / version).is_dir():
        (import_av2 if name == "av2" else import_kitti)(src, data)
    if not (conv / "manifest.json").exists():
        convert_dataset(data, version, conv, ConvertConfig(scale=0.5, classes="detection"))
    priors.write_text(json.dumps({k: list(CATEGORY_BY_NAME[v].size_wlh) for k, v in PRIOR_CATEGORY.items()}))
    return data, conv, priors


def ground_experiment(args, results: dict, store, radius: float = 25.0) -> None:
    """Oracle lift with the ground plane fitted on the points within `radius` m (in-process patch of
    lift.pipeline.ground_plane) against the whole-cloud fit, for seeds 0-2: results["ground/..."] = mAP."""
    import numpy as np

    import pointglip_data.lift.pipeline as lift_pipeline

    whole = lift_pipeline.ground_plane

    def near(points_ego, token, config):
        return whole(points_ego[np.hypot(points_ego[:, 0], points_ego[:, 1]) <= radius], token, config)

    runs = {}  # name: (dataroot, convert folder, version, split, size priors file or None)
    for name, (src, version, split) in IMPORTS.items():
        if src.is_dir():
            data, conv, priors = imported(args, name)
            runs[name] = (data, conv, version, split, priors)
    data, conv = sweeps_dataset(args)
    runs["synthetic sweeps"] = (data, conv, "v1.0-synth", "val", None)
    conv = experiments_dataset(args)
    runs["synthetic val (20 keyframes)"] = (conv.parent / "data", conv, "v1.0-synth", "val", None)
    if (REAL / "v1.0-mini").is_dir():
        runs["nuscenes mini_val"] = (REAL, real_convert(args), "v1.0-mini", "mini_val", None)
    (args.work / "ground").mkdir(parents=True, exist_ok=True)
    for name, (data, conv, version, split, priors) in runs.items():
        dets = oracle_detections(conv / f"coco_{split}.json", args.work / "ground" / f"{name.replace(' ', '_')}.json")
        eval_split = {"val": "synth_val"}.get(split, split)
        for fit, fn in (("whole cloud", whole), (f"within {radius:g} m", near)):
            for seed in (0, 1, 2):
                key = f"ground/{name}/{fit}/seed {seed}"
                if key in results:
                    continue
                lift_pipeline.ground_plane = fn
                try:
                    out = args.work / "ground" / f"{len(results)}.json"
                    r = lift_and_score(
                        data, version, conv, dets, split, eval_split, out, LiftConfig(seed=seed), size_priors=priors
                    )
                finally:
                    lift_pipeline.ground_plane = whole
                results[key] = r["mAP"]
                store()


def ground_md(results: dict) -> str:
    rows: dict[tuple[str, str], list[float]] = {}
    for key, v in results.items():
        if key.startswith("ground/"):
            _, name, fit, _ = key.split("/")
            rows.setdefault((name, fit), []).append(v)
    if not rows:
        return ""
    lines = ["**Ground plane fitted on the whole cloud or within 25 m (oracle lift mAP, lift seeds 0 / 1 / 2)**", "",
             "| data | fit | seed 0 | seed 1 | seed 2 | mean |", "|---|---|---|---|---|---|"]  # fmt: skip
    for (name, fit), v in rows.items():
        lines.append(f"| {name} | {fit} | " + " | ".join(f"{x:.3f}" for x in v) + f" | {sum(v) / len(v):.3f} |")
    return "\n".join(lines) + "\n"


def run_detector(args, conv: Path, results: dict, store) -> None:
    import experiments_detector as ed

    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.infer import BuiltinBackend, DetectSettings, detect
    from pointglip_data.evaluate import evaluate

    dargs = ed.parse_args(["--work", str(args.work / "detector"), "--epochs", str(args.epochs)])
    dargs.threads = args.threads
    split = ed.make_split_files(conv, dargs.work, "instances", [10], [0])[(10, 0)]
    run = args.work / "detector" / "runs" / "10shot_seed0"
    dets_path = args.work / "detector" / "dets_val.json"
    if "detector_2d" not in results:
        row = ed.train_and_score(dargs, conv, split, run)
        results["detector_2d"] = {k: v for k, v in row.items() if k != "config"}
        store()
    if not dets_path.exists():
        val = load_coco(conv / "coco_val.json", conv)
        model = BuiltinBackend.from_checkpoint(run / "best.pt")
        names = list(model.class_names)
        ids = [val.category_id_by_name()[n] for n in names]
        dets = detect(model, val.images, names, ids, DetectSettings())
        dets_path.write_text(json.dumps(dets))
        rep = evaluate(conv / "coco_val.json", dets, allow_empty=True, categories=ids)
        results["detector_2d"]["AP50_check"] = rep.stats[1]
        store()
    data = conv.parent / "data"
    for name in ("lift", "baseline (median depth + prior box)"):
        key = f"detector_3d/{name}"
        if key not in results:
            out = args.work / "detector" / f"boxes3d_{name.split()[0]}.json"
            results[key] = lift_and_score(
                data, "v1.0-synth", conv, dets_path, "val", "synth_val", out, LiftConfig(**VARIANTS[name]), args.workers
            )
            store()


def table_3d(results: dict, prefix: str, title: str) -> str:
    rows = [(k[len(prefix) :], v) for k, v in results.items() if k.startswith(prefix)]
    if not rows:
        return ""
    head = "| run | mAP | NDS | ATE | ASE | AOE | AVE | AAE | " + " | ".join(c for c in DETECTION_NAMES) + " |"
    lines = [
        f"**{title}** (AP per class: mean over 0.5 / 1 / 2 / 4 m)",
        "",
        head,
        "|---" * (8 + len(DETECTION_NAMES)) + "|",
    ]
    for name, r in rows:
        e = r["tp_errors"]
        cells = [f"{r['mAP']:.3f}", f"{r['NDS']:.3f}"] + [
            f"{e[k]:.2f}" for k in ("trans_err", "scale_err", "orient_err", "vel_err", "attr_err")
        ]
        cells += [f"{r['per_class_AP'][c]:.2f}" if r["gt_per_class"].get(c) else "-" for c in DETECTION_NAMES]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def summary_md(results: dict) -> str:
    parts = [
        table_3d(results, "oracle/", "Oracle lift, detector experiments' synthetic val (20 keyframes, no sweeps)"),
        table_3d(results, "sweeps/", "Oracle lift, 2 x 10 synthetic dataset with sweeps (val: 10 keyframes)"),
        table_3d(results, "real/", "Oracle lift, real fixture mini_val (1 keyframe)"),
        table_3d(results, "av2/", "Oracle lift, real Argoverse 2 sweeps (2 keyframes, 9 cameras; nuScenes priors)"),
        table_3d(results, "kitti/", "Oracle lift, real KITTI frame (1 keyframe, image_2; nuScenes priors)"),
        table_3d(results, "detector_3d/", "Built-in detector, 10-shot (instances, seed 0), val detections lifted"),
    ]
    parts.append(ground_md(results))
    d = results.get("detector_2d")
    if d:
        per = ", ".join(f"{k} {v:.3f}" for k, v in d["per_class_AP50"].items())
        parts.append(
            f"2D of the same detections: AP50 {d['AP50']:.3f} (AP {d['AP']:.3f}); per class AP50: {per}; "
            f"trained {d['epochs_run']} epochs (best {d['best_epoch']}), {d['seconds']:.0f} s\n"
        )
    return "\n".join(p for p in parts if p)


def main(argv=None) -> None:
    args = parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    only = {s.strip() for s in args.only.split(",")}
    path = args.work / "results.json"
    results = json.loads(path.read_text()) if path.exists() else {}

    def store() -> None:
        write_json(path, results)

    if only & {"oracle", "ablations", "detector"}:
        conv = experiments_dataset(args)
        data = conv.parent / "data"
        dets = oracle_detections(conv / "coco_val.json", args.work / "oracle_val.json")
        for name, kw in VARIANTS.items():
            if (name == "lift" and "oracle" in only) or (name != "lift" and "ablations" in only):
                key = f"oracle/{name}"
                if key not in results:
                    out = args.work / "oracle" / f"{len(results)}.json"
                    results[key] = lift_and_score(
                        data, "v1.0-synth", conv, dets, "val", "synth_val", out, LiftConfig(**kw), args.workers
                    )
                    store()
    if "oracle" in only:
        data, conv = sweeps_dataset(args)
        dets = oracle_detections(conv / "coco_val.json", args.work / "sweeps_val.json")
        for name, kw in (("lift", {}), ("lift without velocity", {"velocity": False})):
            key = f"sweeps/{name}"
            if key not in results:
                out = args.work / "sweeps" / f"{name.replace(' ', '_')}.json"
                results[key] = lift_and_score(data, "v1.0-synth", conv, dets, "val", "synth_val", out, LiftConfig(**kw))
                store()
    if "real" in only and (REAL / "v1.0-mini").is_dir():
        conv = real_convert(args)
        dets = oracle_detections(conv / "coco_mini_val.json", args.work / "real_val.json")
        for name, kw in VARIANTS.items():
            key = f"real/{name}"
            if key not in results:
                out = args.work / "real" / f"{len([k for k in results if k.startswith('real/')])}.json"
                results[key] = lift_and_score(
                    REAL, "v1.0-mini", conv, dets, "mini_val", "mini_val", out, LiftConfig(**kw)
                )
                store()
    for name, (src, version, split) in IMPORTS.items():
        if "imports" not in only or not src.is_dir():
            continue
        data, conv, priors = imported(args, name)
        dets = oracle_detections(conv / f"coco_{split}.json", args.work / "imports" / f"{name}_oracle.json")
        for variant, kw in VARIANTS.items():
            key = f"{name}/{variant}"
            if key not in results:
                out = args.work / "imports" / name / f"{variant.split(' ')[0]}-{len(results)}.json"
                results[key] = lift_and_score(
                    data, version, conv, dets, split, split, out, LiftConfig(**kw), size_priors=priors
                )
                store()
    if "ground" in only:
        ground_experiment(args, results, store)
    if "detector" in only:
        run_detector(args, experiments_dataset(args), results, store)
    md = summary_md(results)
    (args.work / "results.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
