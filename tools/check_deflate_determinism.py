#!/usr/bin/env python
"""Is each deflater a function of its input alone? The same PNG rows, compressed in many fresh processes.

    python tools/check_deflate_determinism.py [--processes 16] [--keyframes 20]

Converts a few synthetic keyframes with the defaults, takes the scanlines out of every PNG written (the exact input
convert hands its deflater), then compresses all of them with each installed deflater (zlib-ng level 2, which png.py
uses, and with Z_RLE, which it uses for grey rows; ISA-L level 1; libdeflate level 1; zlib level 1) in `--processes`
rounds, one fresh interpreter per deflater and round. A fresh process gets a fresh address-space layout, which is
what a rerun of convert sees. Prints, per deflater, how many buffers came out as more than one distinct stream, and
the time per buffer. A check, not a test: a rare difference needs many processes to show (about 5 minutes with the
defaults).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import pickle
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFLATERS = {  # name: (module, call)
    "zlib-ng level 2 (used)": ("zlib_ng.zlib_ng", lambda m, b: m.compress(b, 2)),
    "zlib-ng level 2, Z_RLE (used for grey rows)": ("zlib_ng.zlib_ng", lambda m, b: _rle(m, b)),
    "ISA-L level 1": ("isal.isal_zlib", lambda m, b: m.compress(b, 1)),
    "libdeflate level 1": ("deflate", lambda m, b: m.zlib_compress(b, 1)),
    "zlib level 1": ("zlib", lambda m, b: m.compress(b, 1)),
}


def _rle(m, b: bytes) -> bytes:
    c = m.compressobj(2, m.DEFLATED, 15, 8, m.Z_RLE)
    return c.compress(b) + c.flush()


def png_scanlines(data: bytes) -> bytes:
    """The inflated IDAT data (filtered scanlines) of a PNG written by convert (one IDAT chunk)."""
    at = data.index(b"IDAT")
    (length,) = struct.unpack(">I", data[at - 4 : at])
    return zlib.decompress(data[at + 4 : at + 4 + length])


def worker(buffers_path: str, name: str) -> None:
    """Child process: compress every buffer with deflater `name`; print JSON of their SHA-1s and the time."""
    module, call = DEFLATERS[name]
    try:
        mod = importlib.import_module(module)
    except ImportError:
        print("null")
        return
    buffers = pickle.loads(Path(buffers_path).read_bytes())
    t0 = time.perf_counter()
    digests = [hashlib.sha1(call(mod, b)).hexdigest() for b in buffers]
    print(json.dumps({"digests": digests, "s_per_buffer": (time.perf_counter() - t0) / len(buffers)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--processes", type=int, default=16, help="rounds: fresh processes per deflater")
    ap.add_argument("--keyframes", type=int, default=20, help="synthetic keyframes to convert (12 PNGs each)")
    ap.add_argument("--worker", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(*args.worker)
        return

    from pointglip_data.convert import ConvertConfig, convert_dataset
    from pointglip_data.synth import SynthConfig, generate

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "synth"
        generate(SynthConfig(scenes=1, samples_per_scene=args.keyframes, sweeps=False), root)
        convert_dataset(root, "v1.0-synth", Path(tmp) / "out", ConvertConfig(), splits=["all"])
        pngs = sorted((Path(tmp) / "out").rglob("*.png"))
        buffers = [png_scanlines(p.read_bytes()) for p in pngs]
        path = Path(tmp) / "buffers.pkl"
        path.write_bytes(pickle.dumps(buffers))
        runs: dict[str, list[dict]] = {name: [] for name in DEFLATERS}
        for i in range(args.processes):
            for name in DEFLATERS:  # one fresh process per deflater, so that none shapes another's memory
                cmd = [sys.executable, __file__, "--worker", str(path), name]
                result = json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)
                if result is not None:
                    runs[name].append(result)
            print(f"\rround {i + 1}/{args.processes}", end="", file=sys.stderr, flush=True)
        print(file=sys.stderr)

    mb = sum(map(len, buffers)) / len(buffers) / 1e6
    print(f"{len(buffers)} buffers ({mb:.1f} MB each on average), each compressed in {args.processes} processes\n")
    print("| deflater | buffers with more than one output | distinct outputs, worst buffer | ms per buffer |")
    print("|---|---:|---:|---:|")
    for name, done in runs.items():
        if not done:
            print(f"| {name} | not installed | | |")
            continue
        counts = [Counter(run["digests"][j] for run in done) for j in range(len(buffers))]
        varying = sum(len(c) > 1 for c in counts)
        worst = max(len(c) for c in counts)
        ms = sorted(run["s_per_buffer"] for run in done)[len(done) // 2] * 1e3
        print(f"| {name} | {varying} of {len(buffers)} | {worst} | {ms:.2f} |")


if __name__ == "__main__":
    main()
