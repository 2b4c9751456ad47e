#!/usr/bin/env python
"""Benchmark `pointglip pose` on rendered RGB-D frames, like the published Tables 1 and 2, with the Open3D
baselines on the same frames, segments and initial guesses, the criteria ablation and the scoring backends.

    .venv/bin/python tools/bench_pose.py                       # full run: 90 frames, ~6 min on one core
    .venv/bin/python tools/bench_pose.py --frames 12           # fewer frames
    .venv/bin/python tools/bench_pose.py --quick               # 6 frames, 500 and 3000 particles only

The process pins itself to one CPU core and one thread per library (OMP, MKL, OpenBLAS, torch) before numpy and
Open3D load, so the CPU-time figures are one-core figures even while other work shares the machine. Times are CPU
time of this process per detection: "pre" the segmentation (the 2D preprocessing), "filter" the registration,
"total" both (median unless marked mean; p95 the 95th percentile); "wall" is the median wall clock beside it.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

_THREAD_VARS = (
    "OMP_NUM_THREADS",
    "MKL_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "NUMEXPR_NUM_THREADS",
    "VECLIB_MAXIMUM_THREADS",
)


def _pin(core: int | None) -> None:
    """One thread per library and (when `core` is set) this process on that core; before numpy is imported."""
    for var in _THREAD_VARS:
        os.environ[var] = "1"
    if core is not None and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {core})


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--frames", type=int, default=90, help="rendered frames, cycling l_block, box, cylinder (default 90)"
    )
    p.add_argument(
        "--seed",
        type=int,
        default=1,
        help="seed of the frames and of every method (default 1; the defaults were tuned on seed 7)",
    )
    p.add_argument("--counts", default="200,500,800,1000,3000,5000,10000", help="particle counts of Tables 1 and 2")
    p.add_argument("--no-box-counts", default=None, help="particle counts of Table 2 (default: --counts)")
    p.add_argument("--skip-no-box", action="store_true", help="skip Table 2 (no 2D preprocessing; the slow part)")
    p.add_argument("--skip-ablation", action="store_true", help="skip the criteria ablation")
    p.add_argument("--skip-baselines", action="store_true", help="skip the Open3D baselines")
    p.add_argument("--skip-backends", action="store_true", help="skip the scoring-backend comparison")
    p.add_argument("--backend-counts", default="1000,3000,10000", help="particle counts of the backend comparison")
    p.add_argument(
        "--real",
        default=str(
            Path(__file__).resolve().parents[1].parent / "shared/fixtures/pcl-real/table_scene_mug_stereo_textured.pcd"
        ),
        help="the real organized PCD frame (PCL's mug scene) of the real-frame table",
    )
    p.add_argument("--real-frames", type=int, default=20, help="random object frames of the real-frame table")
    p.add_argument("--skip-real", action="store_true", help="skip the real-frame table")
    p.add_argument("--real-only", action="store_true", help="only the real-frame table (no rendered frames)")
    p.add_argument("--backend", default=None, help="scoring backend of the filter rows (default: the library's)")
    p.add_argument("--quick", action="store_true", help="6 frames, counts 500 and 3000, no Table 2 beyond 3000")
    p.add_argument("--core", type=int, default=0, help="CPU core to pin to (-1: do not pin; default 0)")
    p.add_argument("--json", dest="json_path", default=None, help="also write all rows and per-frame results as JSON")
    p.add_argument("--markdown", default=None, help="also write the tables as Markdown")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.quick:
        args.frames = min(args.frames, 6)
        args.counts = "500,3000"
    return args


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    _pin(None if args.core < 0 else args.core)

    import platform
    import time

    import numpy as np
    from rich.console import Console

    from pointglip_data.cli.console import make_table, progress_bar
    from pointglip_data.io.atomic import atomic_write_text
    from pointglip_data.io.jsonio import write_json
    from pointglip_data.pose import benchmark as bench
    from pointglip_data.pose.config import PoseConfig

    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is optional here
        torch = None

    counts = [int(c) for c in args.counts.split(",") if c]
    no_box_counts = [int(c) for c in (args.no_box_counts or args.counts).split(",") if c]
    config = PoseConfig(seed=args.seed)
    if args.backend:
        config = config.with_filter(backend=args.backend)
    console = Console(file=sys.stdout, width=200, highlight=False)  # the tables are wide; never wrap them
    started = time.perf_counter()
    frames = [] if args.real_only else bench.make_frames(args.frames, args.seed)
    bank = bench.TemplateBank()
    for name in {f.object_name for f in frames}:  # templates, fields and FPFH are built once, outside the clocks
        bank.pose_filter(name, config)
        bank.fpfh_template(name)

    groups: list[tuple[str, list]] = (
        []
        if args.real_only
        else [("Table 1: with the 2D preprocessing (box)", bench.particle_specs(config, counts, True))]
    )
    if not args.skip_no_box and not args.real_only:
        groups.append(
            ("Table 2: without the 2D preprocessing (whole frame)", bench.particle_specs(config, no_box_counts, False))
        )
    if not args.skip_baselines and not args.real_only:
        reference = bench.particle_specs(config, [3000], True)
        groups.append(
            ("Baselines on the same frames, segments and initial guess", bench.baseline_specs(config) + reference)
        )
    if not args.skip_ablation and not args.real_only:
        groups.append(("Ablation: 3000 particles, box", bench.ablation_specs(config)))
    specs = [s for _, g in groups for s in g]
    unique_specs = list({label: (label, m, c) for label, m, c in specs}.values())

    with progress_bar(not args.quiet and sys.stderr.isatty()) as progress:
        task = progress.add_task("pose benchmark", total=len(frames) * len(unique_specs))
        results = bench.run_rows(unique_specs, frames, bank, args.seed, progress=lambda: progress.advance(task))

    columns = [
        "method",
        "frames",
        "pos mean mm",
        "pos median mm",
        "rot mean rad",
        "rot median rad",
        "success",
        "ADD-S<0.1d",
        "pre ms",
        "filter ms",
        "total mean ms",
        "total ms",
        "total p95 ms",
        "wall ms",
    ]
    keys = [
        "frames",
        "pos_mean_mm",
        "pos_median_mm",
        "rot_mean_rad",
        "rot_median_rad",
        "success",
        "add_s_recall",
        "pre_median_ms",
        "filter_median_ms",
        "total_mean_ms",
        "total_median_ms",
        "total_p95_ms",
        "wall_median_ms",
    ]
    real_title, real_labels, real_note = None, [], ""
    if not args.skip_real:
        real_results, real_note = _real_rows(args, config, bench, progress_bar)
        if real_results:
            real_labels = [f"real: {label}" for label in real_results]
            results.update({f"real: {label}": rs for label, rs in real_results.items()})
            real_title = f"Real frame: PCL's mug scene, template cut from it, {args.real_frames} random object frames"
    summaries = {label: bench.summarise(rs) for label, rs in results.items()}
    if real_title:
        groups.append((real_title, [(label, None, None) for label in real_labels]))
    tables_md = []
    for title, group in groups:
        rows = [[label] + [summaries[label][k] for k in keys] for label, _, _ in group]
        console.print(make_table(title, columns, rows))
        tables_md.append(_markdown(title, columns, rows))

    by_object_labels = [
        lab
        for lab in ("PF 3000 (box)", "PF 3000 (no box)", "Open3D ICP point-to-plane", "Open3D RANSAC+FPFH+ICP")
        if lab in results
    ]
    obj_rows = []
    for label in by_object_labels:
        for name in sorted({r.object_name for r in results[label]}):
            s = bench.summarise([r for r in results[label] if r.object_name == name])
            obj_rows.append([f"{label}: {name}"] + [s[k] for k in keys])
    if obj_rows:
        console.print(make_table("By object", columns, obj_rows))
        tables_md.append(_markdown("By object", columns, obj_rows))

    backend_rows = []
    if not args.skip_backends and frames:
        backend_counts = [int(c) for c in args.backend_counts.split(",") if c]
        backend_rows = _backend_rows(bank, frames[0], config, torch is not None, backend_counts)
        bcols = ["scorer", "particles", "points", "median ms", "vs numpy codes"]
        console.print(make_table("Scoring one iteration (one core)", bcols, backend_rows))
        tables_md.append(_markdown("Scoring one iteration (one core)", bcols, backend_rows))

    machine = (
        f"{_cpu_model()}, {os.cpu_count()} logical CPUs, Python {platform.python_version()}, numpy {np.__version__}"
    )
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    footer = (
        f"{real_note}{len(frames)} frames, seed {args.seed}, pinned to core {args.core}, one thread; machine: {machine}; "
        f"load average at the end {load:.2f}; run took {time.perf_counter() - started:.0f} s"
    )
    console.print(footer)
    if args.markdown:
        atomic_write_text(args.markdown, "\n\n".join(tables_md) + "\n\n" + footer + "\n")
    if args.json_path:
        write_json(
            args.json_path,
            {
                "frames": len(frames),
                "seed": args.seed,
                "machine": machine,
                "summaries": summaries,
                "backends": backend_rows,
                "settings": config.to_dict(),
                "results": {label: [_result_dict(r) for r in rs] for label, rs in results.items()},
            },
        )
    return 0


def _real_rows(args, config, bench, progress_bar) -> tuple[dict, str]:
    """The real-frame rows: the filter and the Open3D baselines on PCL's mug frame, the template cut from the scene
    and handed over in random object frames (true pose known); ({} , note) when the file is absent."""
    import numpy as np

    from pointglip_data.pose.cloud import frame_from_organized_cloud
    from pointglip_data.pose.pcd import read_pcd

    path = Path(args.real)
    if not path.is_file():
        print(f"real frame {path} not found: no real-frame table", file=sys.stderr)
        return {}, ""
    frame, fit = frame_from_organized_cloud(read_pcd(path), None, str(path))
    scan = bench.cut_scan(frame, bench.PCL_MUG_BOX, config.segment, seed=args.seed)
    trials = bench.real_trials(scan, args.real_frames, args.seed)
    box = bench.PCL_MUG_BOX
    specs = bench.particle_specs(config, [3000], True) + bench.baseline_specs(config)
    with progress_bar(not args.quiet and sys.stderr.isatty()) as progress:
        task = progress.add_task("real frame", total=len(trials) * len(specs))
        results = bench.run_real_rows(specs, frame, box, trials, args.seed, progress=lambda: progress.advance(task))
    note = (
        f"real frame {path.name}: {frame.width}x{frame.height}, intrinsics fx {fit.intrinsic[0, 0]:.2f} recovered "
        f"with RMS residual {fit.rms_px:.4f} px, mug box {np.asarray(box).astype(int).tolist()}, scan "
        f"{len(scan.points_cam)} points; "
    )
    return results, note


def _cpu_model() -> str:
    import platform

    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _markdown(title: str, columns: list[str], rows: list[list]) -> str:
    def fmt(v, column: str) -> str:
        if not isinstance(v, float):
            return str(v)
        if column.endswith("rad"):
            return f"{v:.3f}"
        if column in ("success", "ADD-S<0.1d"):
            return f"{v:.2f}"
        if column == "vs numpy codes":
            return f"{v:.1f}x"
        return f"{v:.2f}" if column.endswith("mm") and "ms" not in column else f"{v:.1f}"

    lines = [f"**{title}**", "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(fmt(v, c) for v, c in zip(row, columns)) + " |" for row in rows]
    return "\n".join(lines)


def _result_dict(r) -> dict:
    e = r.errors
    return {
        "frame": r.frame,
        "object": r.object_name,
        "failure": r.failure,
        "position_m": None if e is None else e.position_m,
        "rotation_rad": None if e is None else e.rotation_rad,
        "add_s_m": None if e is None else e.add_s_m,
        "success": None if e is None else e.success,
        "preprocess_ms": r.preprocess_ms,
        "filter_ms": r.filter_ms,
        "total_ms": r.total_ms,
        "wall_ms": r.total_wall_ms,
    }


def _backend_rows(bank, bf, config, with_torch: bool, counts: list[int]) -> list[list]:
    """One scoring iteration by each scorer on the same particles: the voxel field with feature codes (numpy,
    the compiled packed field, torch), the field with exact features, and a KD-tree on the template (scipy cKDTree
    query per point)."""
    import time

    import numpy as np
    from scipy.spatial import cKDTree

    from pointglip_data.pose.likelihood import Observation, score_particles, score_particles_exact
    from pointglip_data.pose.rotations import random_rotations
    from pointglip_data.pose.segment import segment_object

    pose_filter = bank.pose_filter(bf.object_name, config)
    template, field, lik = pose_filter.template, pose_filter.field, config.likelihood
    segment = segment_object(bf.frame, bf.box_xyxy, config.segment, np.random.default_rng(0))
    obs = Observation.from_segment(segment, config.filter.points, np.random.default_rng(0))
    tree = cKDTree(template.points_obj)

    def kdtree_scores(rot, t):
        # The same distance coherence via KD-tree queries of every particle's points (no field, no codes).
        p_obj = np.einsum("pji,pnj->pni", rot, obs.points_cam[None].astype(np.float64) - t[:, None, :])
        d, _ = tree.query(p_obj.reshape(-1, 3), workers=1)
        d = d.reshape(len(rot), -1)
        return np.mean((d < lik.max_distance_m) / (1 + (d / lik.distance_sigma_m) ** 2), axis=1)

    def timed(fn, repeats=7):
        fn()
        times = []
        for _ in range(repeats):
            t0 = time.process_time()
            fn()
            times.append(1000 * (time.process_time() - t0))
        return float(np.median(times))

    rows = []
    for n in counts:
        rng = np.random.default_rng(n)
        rot = random_rotations(n, rng)
        t = segment.centroid + rng.normal(0, 0.01, (n, 3))
        ref = timed(lambda: score_particles(rot, t, obs, field, lik, "numpy"))
        rows.append(["voxel field + feature codes, numpy", n, len(obs.points_cam), ref, 1.0])
        ms = timed(lambda: score_particles(rot, t, obs, field, lik, "numba"))
        rows.append(["packed field + feature codes, numba (default)", n, len(obs.points_cam), ms, ms / ref])
        if with_torch:
            ms = timed(lambda: score_particles(rot, t, obs, field, lik, "torch"))
            rows.append(["voxel field + feature codes, torch", n, len(obs.points_cam), ms, ms / ref])
        ms = timed(lambda: score_particles_exact(rot, t, obs, field, lik))
        rows.append(["voxel field + exact features, numpy", n, len(obs.points_cam), ms, ms / ref])
        ms = timed(lambda: kdtree_scores(rot, t), repeats=3)
        rows.append(["KD-tree on the template (distance only)", n, len(obs.points_cam), ms, ms / ref])
    return rows


if __name__ == "__main__":
    sys.exit(main())
