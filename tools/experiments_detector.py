"""Experiments of the built-in grounding detector on the synthetic dataset (results go to docs/benchmarks.md).

    .venv/bin/python tools/experiments_detector.py --work /tmp/detector-exp            # everything
    .venv/bin/python tools/experiments_detector.py --work /tmp/detector-exp --only shots --shots 10 --seeds 0

Runs, each on the same synthetic dataset (synth -> convert at --scale, the devkit's 10 detection classes):
- shots:    K-shot instance splits (TFA protocol, union) for --shots x --seeds: AP, AP50, AP75 on val;
- percent:  p% image splits (--percent x --seeds), the paper's fine-tune sets;
- baselines: random boxes (sized like each split's boxes) and the non-learned depth-blob detector on val;
- heldout:  a 10-shot split without --heldout classes; AP on those classes given only their names, next to seen ones;
- transfer: the 10-shot split trained on camera images and evaluated on depth maps (the paper's image-to-depth
            setting), next to the same split trained on depth;
- synonyms: the 10-shot seed-0 checkpoint prompted with one class at a time, by its own name and by a synonym
            never trained ("lorry" for truck): how far the pretrained text side carries a renamed class;
- time:     seconds per training epoch and per validation pass (from every run's metrics).
Every run's result is stored in WORK/results.json as it finishes, so a rerun skips finished runs. The summary
(markdown tables) is printed at the end and written to WORK/results.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pointglip_data.detector.config import ModelConfig, TrainConfig, to_dict
from pointglip_data.io.jsonio import write_json


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", type=Path, required=True, help="working folder (dataset, splits, runs, results)")
    p.add_argument("--scenes", type=int, default=10)
    p.add_argument("--samples-per-scene", type=int, default=10)
    p.add_argument("--scale", type=float, default=0.25)
    p.add_argument("--shots", default="1,3,5,10")
    p.add_argument("--percent", default="1,2,5")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--heldout", default="bus,motorcycle,barrier", help="classes left out of the heldout run")
    p.add_argument("--epochs", type=int, default=30, help="maximum epochs per run (early stopping, patience 8)")
    p.add_argument("--image-size", type=int, default=ModelConfig().image_max_side)
    p.add_argument("--input", default="auto", help="input encoding: auto (default), rendering or hha")
    p.add_argument("--data", type=Path, default=None, help="an existing convert output folder to use instead")
    p.add_argument("--threads", type=int, default=1, help="torch threads per run (1 on a shared machine)")
    p.add_argument("--jobs", type=int, default=1, help="training runs in parallel (processes)")
    p.add_argument(
        "--only", default="shots,percent,baselines,heldout,transfer,synonyms", help="comma list of experiments to run"
    )
    return p.parse_args(argv)


def ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def ensure_dataset(args) -> Path:
    """synth + convert once (camera images too, for the transfer run); returns the converted folder."""
    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.synth import SynthConfig, generate

    if args.data is not None:
        return args.data
    data, conv = args.work / "data", args.work / "converted"
    if not (conv / "coco_val.json").is_file():
        cfg = SynthConfig(
            scenes=args.scenes, samples_per_scene=args.samples_per_scene, seed=0, sweeps=False, camera_images=True
        )
        if not (data / cfg.version).is_dir():
            generate(cfg, data)
        convert_dataset(
            data, cfg.version, conv, ConvertConfig(scale=args.scale, classes="detection", camera_images=True)
        )
    return conv


def make_split_files(conv: Path, work: Path, protocol: str, values: list, seeds: list[int], classes=None) -> dict:
    """Write the fewshot splits of conv's training file under work (never into a --data folder); returns
    {(value, seed): path}. K-shot splits of one seed are nested, so the same K drawn beside other Ks is the same."""
    from pointglip_data.fewshot import FewshotConfig, make_splits, write_splits

    folder = work / "splits" / (protocol + ("-" + "-".join(classes) if classes else "")).replace(" ", "_")
    if protocol == "percent":
        cfg = FewshotConfig(protocol="percent", shots=(), percents=tuple(values), seeds=tuple(seeds), stratify=True)
    else:
        cfg = FewshotConfig(
            protocol=protocol, shots=tuple(values), seeds=tuple(seeds), classes=tuple(classes) if classes else None
        )
    result = make_splits(conv / "coco_train.json", cfg)
    write_splits(result, folder, overwrite=True)
    return {(s.value, s.seed): folder / s.file_name for s in result.splits}


def train_and_score(args, conv: Path, split: Path, run: Path, image_field: str = "file_name") -> dict:
    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.infer import BuiltinBackend, DetectSettings, detect
    from pointglip_data.detector.train import train
    from pointglip_data.evaluate import evaluate

    encoding = args.input if image_field == "file_name" else "rendering"
    cfg = TrainConfig(
        model=ModelConfig(image_max_side=args.image_size, input_encoding=encoding),
        epochs=args.epochs,
        val_max_images=0,
        threads=args.threads,
        image_field=image_field,
    )
    t0 = time.perf_counter()
    result = train(cfg, split, conv / "coco_val.json", conv, run, overwrite=True)
    seconds = time.perf_counter() - t0
    val = load_coco(conv / "coco_val.json", conv)
    model = BuiltinBackend.from_checkpoint(run / "best.pt")
    names = list(model.class_names)
    ids = [val.category_id_by_name()[n] for n in names]
    report = evaluate(
        conv / "coco_val.json",
        detect(model, val.images, names, ids, DetectSettings()),
        allow_empty=True,
        categories=ids,
    )
    epochs = result.metrics
    return {
        "split": split.name,
        "train_images": len(load_coco(split, conv, check_files=False).images),
        "AP": report.stats[0],
        "AP50": report.stats[1],
        "AP75": report.stats[2],
        "per_class_AP50": {c.name: c.ap50 for c in report.categories},
        "best_epoch": result.best_epoch,
        "epochs_run": result.epochs_run,
        "stopped": result.stopped,
        "seconds": round(seconds, 1),
        "epoch_train_seconds": float(np.median([e["train_seconds"] for e in epochs])),
        "epoch_val_seconds": float(np.median([e["val_seconds"] for e in epochs])),
        "config": to_dict(cfg),
    }


def baselines(args, conv: Path, splits: dict) -> dict:
    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.infer import DetectSettings, detect, open_backend
    from pointglip_data.evaluate import evaluate

    val = load_coco(conv / "coco_val.json", conv)
    names, ids = list(val.categories.values()), list(val.categories)
    out = {}
    rep = evaluate(
        conv / "coco_val.json",
        detect(open_backend("depth-blob"), val.images, names, ids, DetectSettings()),
        allow_empty=True,
    )
    out["depth-blob"] = {"AP": rep.stats[0], "AP50": rep.stats[1], "AP75": rep.stats[2]}
    rows = []
    for (_k, seed), split in sorted(splits.items()):
        backend = open_backend("random-boxes", seed=seed, train_json=str(split))
        rep = evaluate(
            conv / "coco_val.json", detect(backend, val.images, names, ids, DetectSettings()), allow_empty=True
        )
        rows.append({"split": split.name, "AP": rep.stats[0], "AP50": rep.stats[1], "AP75": rep.stats[2]})
    out["random-boxes"] = rows
    return out


def heldout_scores(args, conv: Path, seed: int) -> dict:
    """Train a K-shot split (the largest K) without the held-out classes, then ask for every class by name; AP50 on
    held-out vs seen classes."""
    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.infer import BuiltinBackend, DetectSettings, detect
    from pointglip_data.evaluate import evaluate

    held = [h.strip() for h in args.heldout.split(",") if h.strip()]
    val = load_coco(conv / "coco_val.json", conv)
    seen = [n for n in val.categories.values() if n not in held]
    k = max(ints(args.shots))
    split = make_split_files(conv, args.work, "instances", [k], [seed], classes=seen)[(k, seed)]
    # The split must not carry the held-out classes' boxes at all (fewshot keeps only sampled classes' boxes).
    coco = json.loads(split.read_text())
    held_ids = {cid for cid, n in val.categories.items() if n in held}
    coco["annotations"] = [a for a in coco["annotations"] if a["category_id"] not in held_ids]
    split.write_text(json.dumps(coco))
    run = args.work / "runs" / f"heldout_seed{seed}"
    row = train_and_score(args, conv, split, run)
    model = BuiltinBackend.from_checkpoint(run / "best.pt")
    names = list(val.categories.values())
    ids = list(val.categories)
    report = evaluate(conv / "coco_val.json", detect(model, val.images, names, ids, DetectSettings()), allow_empty=True)
    per = {c.name: c.ap50 for c in report.categories}
    row["heldout"] = {n: per[n] for n in held}
    row["seen"] = {n: per[n] for n in seen}
    row["heldout_mean_AP50"] = float(np.mean([v for v in row["heldout"].values() if v >= 0]))
    row["seen_mean_AP50"] = float(np.mean([v for v in row["seen"].values() if v >= 0]))
    return row


SYNONYMS = {
    "truck": "lorry",
    "car": "automobile",
    "pedestrian": "person",
    "traffic cone": "pylon",
    "bicycle": "bike",
    "barrier": "road barricade",
}


def synonym_scores(conv: Path, checkpoint: Path) -> dict:
    """AP50 of each class prompted alone, by its trained name and by an untrained synonym."""
    from pointglip_data.detector.data import load_coco
    from pointglip_data.detector.infer import BuiltinBackend, DetectSettings, detect
    from pointglip_data.evaluate import evaluate

    val = load_coco(conv / "coco_val.json", conv)
    model = BuiltinBackend.from_checkpoint(checkpoint)
    ids = {n: i for i, n in val.categories.items()}
    rows = {}
    for name, synonym in SYNONYMS.items():
        row = {}
        for prompt in (name, synonym):
            dets = detect(model, val.images, [prompt], [ids[name]], DetectSettings())
            report = evaluate(conv / "coco_val.json", dets, allow_empty=True)
            row[prompt] = next(c.ap50 for c in report.categories if c.name == name)
        rows[name] = {"synonym": synonym, "name_AP50": row[name], "synonym_AP50": row[synonym]}
    return {"checkpoint": str(checkpoint), "classes": rows}


def summarize(results: dict) -> str:
    lines = []

    def ms(vals):
        a = np.asarray(vals, dtype=float) * 100
        return f"{a.mean():.2f} ± {a.std():.2f}" if len(a) > 1 else f"{a.mean():.2f}"

    shot_rows = [r for k, r in results.items() if k.startswith("shots/")]
    if shot_rows:
        lines += [
            "| split | seeds | train images | AP | AP50 | AP75 | epochs (best) | s/epoch |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        groups: dict = {}
        for k, r in results.items():
            if k.startswith(("shots/", "percent/")):
                groups.setdefault(k.split("/")[1], []).append(r)
        for name, rows in groups.items():
            lines.append(
                f"| {name} | {len(rows)} | {np.mean([r['train_images'] for r in rows]):.0f} "
                f"| {ms([r['AP'] for r in rows])} | {ms([r['AP50'] for r in rows])} "
                f"| {ms([r['AP75'] for r in rows])} "
                f"| {np.mean([r['epochs_run'] for r in rows]):.0f} ({np.mean([r['best_epoch'] for r in rows]):.0f}) "
                f"| {np.mean([r['epoch_train_seconds'] + r['epoch_val_seconds'] for r in rows]):.1f} |"
            )
    if "baselines" in results:
        b = results["baselines"]
        lines += [
            "",
            "| baseline | AP | AP50 | AP75 |",
            "| --- | --- | --- | --- |",
            f"| depth-blob (non-learned) | {ms([b['depth-blob']['AP']])} | {ms([b['depth-blob']['AP50']])} "
            f"| {ms([b['depth-blob']['AP75']])} |",
            f"| random boxes (split-sized, {len(b['random-boxes'])} splits) | {ms([r['AP'] for r in b['random-boxes']])} "
            f"| {ms([r['AP50'] for r in b['random-boxes']])} | {ms([r['AP75'] for r in b['random-boxes']])} |",
        ]
    for k, r in results.items():
        if k.startswith("heldout/"):
            lines += [
                "",
                f"held-out classes ({k}): mean AP50 held-out {100 * r['heldout_mean_AP50']:.2f}, "
                f"seen {100 * r['seen_mean_AP50']:.2f}; per held-out class "
                + ", ".join(f"{n} {100 * v:.2f}" for n, v in r["heldout"].items()),
            ]
    if "synonyms" in results:
        lines += [
            "",
            "| class (prompted alone) | AP50 by its name | synonym | AP50 by the synonym |",
            "| --- | --- | --- | --- |",
        ]
        for name, r in results["synonyms"]["classes"].items():
            lines.append(f"| {name} | {100 * r['name_AP50']:.2f} | {r['synonym']} | {100 * r['synonym_AP50']:.2f} |")
    for k, r in results.items():
        if k.startswith("transfer/"):
            lines += ["", f"{k}: AP {100 * r['AP']:.2f}, AP50 {100 * r['AP50']:.2f}, AP75 {100 * r['AP75']:.2f}"]
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    results_path = args.work / "results.json"
    results = json.loads(results_path.read_text()) if results_path.is_file() else {}
    only = set(args.only.split(","))
    seeds = ints(args.seeds)
    conv = ensure_dataset(args)
    results["machine"] = {
        "python": platform.python_version(),
        "processor": platform.processor(),
        "cpus": __import__("os").cpu_count(),
        "threads": args.threads,
    }

    tasks: list[tuple[str, object, tuple]] = []  # (result key, function, arguments), run below

    shot_splits = make_split_files(conv, args.work, "instances", ints(args.shots), seeds)
    if "shots" in only:
        for (k, seed), split in sorted(shot_splits.items()):
            tasks.append(
                (
                    f"shots/{k}-shot/seed{seed}",
                    train_and_score,
                    (args, conv, split, args.work / "runs" / f"{k}shot_seed{seed}"),
                )
            )
    if "percent" in only:
        pct = [float(p) for p in args.percent.split(",")]
        for (p, seed), split in sorted(make_split_files(conv, args.work, "percent", pct, seeds).items()):
            tasks.append(
                (
                    f"percent/{p:g}%/seed{seed}",
                    train_and_score,
                    (args, conv, split, args.work / "runs" / f"{p:g}pct_seed{seed}"),
                )
            )
    if "heldout" in only:
        tasks.append((f"heldout/seed{seeds[0]}", heldout_scores, (args, conv, seeds[0])))
    if "transfer" in only:
        k = max(ints(args.shots))
        tasks.append(
            (
                f"transfer/camera-to-depth/{k}-shot/seed{seeds[0]}",
                train_and_score,
                (args, conv, shot_splits[(k, seeds[0])], args.work / "runs" / "transfer_camera", "camera_file_name"),
            )
        )
    if "baselines" in only and "baselines" not in results:
        results["baselines"] = baselines(args, conv, shot_splits)
        write_json(results_path, results)
    todo = [t for t in tasks if t[0] not in results]
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = {pool.submit(fn, *fargs): key for key, fn, fargs in todo}
        for future in as_completed(futures):
            key = futures[future]
            results[key] = future.result()
            write_json(results_path, results)
            print(f"done {key}: AP50 {100 * results[key]['AP50']:.2f}", flush=True)
    k = max(ints(args.shots))
    checkpoint = args.work / "runs" / f"{k}shot_seed{seeds[0]}" / "best.pt"
    if "synonyms" in only and "synonyms" not in results and checkpoint.is_file():
        results["synonyms"] = synonym_scores(conv, checkpoint)
        write_json(results_path, results)
    summary = summarize(results)
    (args.work / "results.md").write_text(summary + "\n")
    print(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
