"""Benchmark `fewshot` against the reference samplers, side by side on the same nuScenes-sized COCO dict.

- instances: our `make_splits` (TFA protocol, 1/2/3/5/10/30 shots, nested, target-only) against a re-implementation
  of the loop in TFA's datasets/prepare_coco_few_shot.py (Python `random`, per class: repeated `random.sample` of
  `shots` images, take an image while its boxes fit, until exactly `shots`; accumulating across shots).
- images: our GLIP protocol against a re-implementation of GLIP's COCODataset few_shot walk (sorted ids, shuffled
  with random.Random(seed), per-image annotation look-up, take while any class is still needed).

"sample" starts from the parsed file (the reference's dict; our validated index) and stops before writing files; ours
includes building every split's COCO dict and manifest entry. "end to end" adds reading the file (json.load for the
reference, as TFA does; orjson + validation + indexing for ours).

    .venv/bin/python tools/bench_fewshot.py --keyframes 28130 --seeds 10
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import random
import sys
import time
import warnings
from collections import defaultdict
from pathlib import Path

SHOTS = (1, 2, 3, 5, 10, 30)


def _generator():
    path = Path(__file__).with_name("fewshot_nuscenes_like_coco.py")
    spec = importlib.util.spec_from_file_location("fewshot_nuscenes_like_coco", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.nuscenes_like_coco


def tfa_reference(data: dict, seeds: range) -> dict:
    """TFA's sampling loop (our re-implementation of its algorithm); returns {(seed, class, shots): boxes}."""
    anno = defaultdict(list)
    for a in data["annotations"]:
        if a["iscrowd"] == 1:
            continue
        anno[a["category_id"]].append(a)
    totals = {}
    for seed in seeds:
        random.seed(seed)
        for c in (cat["id"] for cat in data["categories"]):
            img_ids: dict[int, list] = {}
            for a in anno[c]:
                img_ids.setdefault(a["image_id"], []).append(a)
            sample_shots: list = []
            taken: set[int] = set()
            for shots in SHOTS:
                while True:
                    for img in random.sample(list(img_ids.keys()), shots):
                        if img in taken or len(img_ids[img]) + len(sample_shots) > shots:
                            continue
                        sample_shots.extend(img_ids[img])
                        taken.add(img)
                        if len(sample_shots) == shots:
                            break
                    if len(sample_shots) == shots:
                        break
                totals[(seed, c, shots)] = len(sample_shots)
    return totals


def glip_reference(data: dict, seeds: range, shots=(1, 3, 10)) -> dict:
    """GLIP's COCODataset few_shot walk (our re-implementation); returns {(seed, shots): images taken}."""
    img_to_anns = defaultdict(list)
    for a in data["annotations"]:
        img_to_anns[a["image_id"]].append(a)
    ids = sorted(i for i in (im["id"] for im in data["images"]) if img_to_anns[i])
    max_cat = max(c["id"] for c in data["categories"])
    out = {}
    for seed in seeds:
        for k in shots:
            order = list(ids)
            random.Random(seed + 1).shuffle(order)  # GLIP shuffles only for a seed != 0
            freq = [k] * max_cat
            taken = 0
            for img in order:
                cats = {a["category_id"] for a in img_to_anns[img]}
                if sum(freq[c - 1] > 0 for c in cats):
                    taken += 1
                    for c in cats:
                        freq[c - 1] -= 1
            out[(seed, k)] = taken
    return out


def timed(fn, *args, **kw):
    """(value, CPU seconds of this process). Both sides are single-threaded Python/numpy; CPU time is what they
    cost, and unlike wall time it does not grow when other jobs share the machine. Wall time is printed too."""
    start_wall, start_cpu = time.perf_counter(), time.process_time()
    value = fn(*args, **kw)
    cpu, wall = time.process_time() - start_cpu, time.perf_counter() - start_wall
    WALL.append(wall)
    return value, cpu


WALL: list[float] = []


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--keyframes", type=int, default=28130, help="nuScenes train has 28,130 keyframes")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--work", type=Path, default=Path("/tmp/bench_fewshot"), help="folder for the COCO file")
    args = parser.parse_args()
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from pointglip_data.fewshot import FewshotConfig, load_coco, make_splits
    from pointglip_data.io.jsonio import write_json

    data, t_gen = timed(_generator(), args.keyframes)
    path = args.work / "coco_train.json"
    write_json(path, data, indent=False)
    del data
    print(f"{path}: {path.stat().st_size / 1e6:.0f} MB (generated in {t_gen:.1f} s CPU); times below are CPU seconds")
    seeds = range(args.seeds)

    data, t_json = timed(lambda: json.loads(path.read_bytes()))  # TFA reads its file with json.load
    print(
        f"data: {len(data['images']):,} images, {len(data['annotations']):,} boxes, {len(data['categories'])} classes"
    )
    src, t_index = timed(load_coco, path)  # ours: orjson + validation + arrays
    tfa, t_tfa = timed(tfa_reference, data, seeds)
    cfg = FewshotConfig(protocol="instances", shots=SHOTS, seeds=tuple(seeds), multi_class="target-only")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours, t_ours = timed(make_splits, src, cfg)
    exact_ours = all(c["boxes"] == s.value for s in ours.splits for c in s.stats["classes"])
    exact_tfa = all(v == k for (_, _, k), v in tfa.items())
    n = len(SHOTS) * args.seeds
    print(f"read: json.load {t_json:.2f} s; load_coco (orjson, validate, index) {t_index:.2f} s")
    print(f"instances, {n} splits ({len(SHOTS)} shots x {args.seeds} seeds):")
    print(
        f"  TFA loop (reference)      sample {t_tfa:7.2f} s   end to end {t_json + t_tfa:7.2f} s   exact K: {exact_tfa}"
    )
    print(
        f"  pointglip make_splits     sample {t_ours:7.2f} s   end to end {t_index + t_ours:7.2f} s   exact K: {exact_ours}"
    )
    print(
        f"  ratio reference / ours    sample {t_tfa / t_ours:6.1f}x   end to end {(t_json + t_tfa) / (t_index + t_ours):6.1f}x"
    )

    glip, t_glip = timed(glip_reference, data, seeds)
    cfg = FewshotConfig(protocol="images", shots=(1, 3, 10), seeds=tuple(seeds))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ours_img, t_ours_img = timed(make_splits, src, cfg)
    print(f"images, {3 * args.seeds} splits (1/3/10 shots x {args.seeds} seeds):")
    print(f"  GLIP walk (reference)     sample {t_glip:7.2f} s   end to end {t_json + t_glip:7.2f} s")
    print(f"  pointglip make_splits     sample {t_ours_img:7.2f} s   end to end {t_index + t_ours_img:7.2f} s")
    print(
        f"  ratio reference / ours    sample {t_glip / t_ours_img:6.1f}x   end to end "
        f"{(t_json + t_glip) / (t_index + t_ours_img):6.1f}x"
    )
    names = [
        "generate",
        "json.load",
        "load_coco",
        "TFA loop",
        "make_splits instances",
        "GLIP walk",
        "make_splits images",
    ]
    print("  wall seconds: " + ", ".join(f"{n} {w:.2f}" for n, w in zip(names, WALL)))
    sizes_ref = sorted(glip.values())
    sizes_ours = sorted(s.stats["units"] for s in ours_img.splits)
    print(
        f"  images per split: reference {sizes_ref[0]}-{sizes_ref[-1]}, ours {sizes_ours[0]}-{sizes_ours[-1]} "
        "(different RNGs, same rule)"
    )


if __name__ == "__main__":
    main()
