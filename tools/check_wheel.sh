#!/usr/bin/env bash
# The wheel a user gets: build it from the tracked files, install it into two fresh venvs (the core toolkit; every
# extra) with constraints.txt (torch stays the CPU 2.13.0 build), and run every subcommand once on a tiny synthetic
# dataset. The core venv must run synth, info, convert, preview, fewshot and evaluate (with the schema-validated
# report), and train / detect / demo / pose must stop with exit 8 naming the extra to install. The full venv runs
# train, detect and the pose commands. Run by .ci/run; alone: bash tools/check_wheel.sh [--core-only]
# CHECK_WHEEL_KEEP=DIR keeps the two venvs in DIR and only reinstalls the wheel into them (quick local reruns; CI
# always starts from fresh venvs).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PY=${PYTHON:-python3}
CORE_ONLY=0; [ "${1:-}" = "--core-only" ] && CORE_ONLY=1
WORK=$(mktemp -d "${TMPDIR:-/tmp}/pointglip-wheel.XXXXXX")
# Removing two venvs (torch included) takes minutes on a busy disk: do it in the background, not on CI's clock.
trap '( rm -rf "$WORK" >/dev/null 2>&1 & )' EXIT
VENVS=${CHECK_WHEEL_KEEP:-$WORK}
t0=$SECONDS
step() { echo "check_wheel [$((SECONDS - t0))s]: $*"; }

# --- build from the files git sees (tracked and not ignored): a stale build/ or an ignored file never reaches the wheel ---
step "building the wheel"
mkdir -p "$WORK/src"
git ls-files -z --cached --others --exclude-standard | xargs -0 cp -P --parents -t "$WORK/src" 2>/dev/null || true
PIP_BUILD=.venv/bin/python
"$PIP_BUILD" -m pip wheel -q --no-deps --no-build-isolation -w "$WORK/dist" "$WORK/src" >/dev/null
WHEEL=$(ls "$WORK"/dist/pointglip_data-*.whl)
"$PIP_BUILD" - "$WHEEL" <<'PYEOF'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
schemas = [n for n in names if n.startswith("pointglip_data/schemas/") and n.endswith(".schema.json")]
assert "pointglip_data/schemas/report.schema.json" in schemas, f"the wheel lacks the JSON Schemas: {schemas}"
assert not any(n.startswith(("tests/", "tools/")) for n in names), "the wheel holds tests or tools"
PYEOF

expect() {  # expect CODE PATTERN -- command...: the exit code and a one-line stderr that matches PATTERN
  local code=$1 pattern=$2; shift 3
  set +e; "$@" >"$WORK/out.txt" 2>"$WORK/err.txt"; local rc=$?; set -e
  if [ "$rc" -ne "$code" ] || ! grep -qE "$pattern" "$WORK/err.txt" || grep -q "Traceback" "$WORK/err.txt"; then
    echo "FAILED: $* -> exit $rc (wanted $code, stderr matching '$pattern')" >&2
    cat "$WORK/err.txt" >&2; exit 1
  fi
}

# --- the core install: no extras ---
step "core venv"
make_venv() {  # make_venv NAME REQUIREMENT: a venv with the wheel installed as REQUIREMENT
  if [ -x "$VENVS/$1/bin/python" ] && [ -n "${CHECK_WHEEL_KEEP:-}" ]; then
    "$VENVS/$1/bin/python" -m pip install -q --no-compile --force-reinstall --no-deps "$WHEEL"
  else
    "$PY" -m venv "$VENVS/$1"
    "$VENVS/$1/bin/python" -m pip install -q --no-compile -c constraints.txt "$2" 2>&1 | { grep -v "^WARNING: Location" || true; }
  fi
}
# The full install (torch, transformers, open3d: mostly disk work) runs beside the core checks.
if [ "$CORE_ONLY" -eq 0 ]; then
  make_venv full "${WHEEL}[pose,detector]" >"$WORK/full-install.log" 2>&1 &
  FULL_PID=$!
fi
make_venv core "$WHEEL"
cd "$WORK"  # away from the source tree: only the installed package is importable
P="$VENVS/core/bin/pointglip"
D="$WORK/data"
"$P" --help >/dev/null
"$VENVS/core/bin/python" -c "import torch" 2>/dev/null && { echo "the core install pulled torch" >&2; exit 1; }
step "core: synth, info, convert, preview, fewshot, evaluate"
"$P" synth --out "$D" --scenes 2 --samples-per-scene 2 --objects 30 --no-sweeps --no-camera-images -q
"$P" info "$D" --version v1.0-synth -q
"$P" convert "$D" --version v1.0-synth --out "$WORK/conv" --scale 0.25 -q
"$P" preview "$WORK/conv" --out "$WORK/preview.png" --no-camera >/dev/null
[ -s "$WORK/preview.png" ]
"$P" fewshot "$WORK/conv/coco_train.json" --out "$WORK/splits" --shots 1 --seeds 0 --skip-empty-classes -q
ls "$WORK"/splits/*.json >/dev/null
# Detections: the val ground truth boxes, shifted a little, as a results file.
"$VENVS/core/bin/python" - "$WORK/conv/coco_val.json" "$WORK/dets.json" <<'PYEOF'
import json, sys
gt = json.load(open(sys.argv[1]))
dets = [{"image_id": a["image_id"], "category_id": a["category_id"], "score": 0.5 + 0.5 * (i % 2),
         "bbox": [a["bbox"][0] + 1.0, a["bbox"][1], a["bbox"][2], a["bbox"][3]]} for i, a in enumerate(gt["annotations"])]
json.dump(dets, open(sys.argv[2], "w"))
PYEOF
"$P" evaluate --gt "$WORK/conv/coco_val.json" --results "$WORK/dets.json" --out "$WORK/report" -q
[ -s "$WORK/report/report.json" ]
step "core: train, detect, demo, pose need their extras (exit 8)"
expect 8 "install the 'detector' extra" -- "$P" train --train "$WORK/conv/coco_train.json" --val "$WORK/conv/coco_val.json" --out "$WORK/run" --epochs 1
expect 8 "install the 'detector' extra" -- "$P" detect --images "$WORK/conv/coco_val.json" --out "$WORK/d.json" --checkpoint "$WORK/run"
expect 8 "install the 'detector' extra" -- "$P" demo --tiny --out "$WORK/demo"
expect 8 "install the 'pose' extra" -- "$P" pose render --out "$WORK/frame"
# A one-triangle mesh, so template gets past its input checks to the mesh reader (open3d). estimate needs a
# template, which only template (open3d) makes: the full venv runs it.
printf 'ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n0.1 0 0\n0 0.1 0\n3 0 1 2\n' >"$WORK/tri.ply"
expect 8 "install the 'pose' extra" -- "$P" pose template --mesh "$WORK/tri.ply" --out "$WORK/tpl.npz"
cd "$ROOT"
[ "$CORE_ONLY" -eq 1 ] && { step "core install passed (full install skipped)"; exit 0; }

# --- every extra ---
step "full venv (pose, detector)"
wait "$FULL_PID" || { cat "$WORK/full-install.log" >&2; echo "the full install failed" >&2; exit 1; }
"$VENVS/full/bin/python" -c "import torch; assert torch.__version__.startswith('2.13.0') and not torch.version.cuda, torch.__version__"
cd "$WORK"
P="$VENVS/full/bin/pointglip"
step "full: train, detect, pose render / template / estimate"
SPLIT=$(ls "$WORK"/splits/*shot*.json | head -1)
"$P" train --train "$SPLIT" --val "$WORK/conv/coco_val.json" --images "$WORK/conv" --out "$WORK/run" --epochs 1 \
  --image-size 96 --batch 4 --val-max-images 4 --threads 1 -q
"$P" detect --images "$WORK/conv/coco_val.json" --out "$WORK/d.json" --checkpoint "$WORK/run" --threads 1 -q
"$P" evaluate --gt "$WORK/conv/coco_val.json" --results "$WORK/d.json" --json >/dev/null
"$P" pose render --out "$WORK/frame" -q
"$P" pose template --mesh "$WORK/frame/mesh.ply" --out "$WORK/tpl.npz" -q
"$P" pose estimate --particles 600 --iterations 4 --template "$WORK/tpl.npz" --color "$WORK/frame/color.png" --depth "$WORK/frame/depth.png" \
  --intrinsics "$WORK/frame/intrinsics.json" --box "$WORK/frame/box.json" --out "$WORK/pose.json" -q
[ -s "$WORK/pose.json" ]
cd "$ROOT"
step "wheel check passed"
