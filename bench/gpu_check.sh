#!/usr/bin/env bash
# The benchmarks on a CUDA machine, in under 10 minutes, ending in one summary: MineCLIP
# (bench.run --quick) and the OpenCLIP backend (bench.openclip_backends --quick), both on cuda.
#
# GPU machines here have no internet, so what the project needs beyond their image's torch is
# prepared beforehand, on a machine that reaches PyPI, and carried:
#
#   bash bench/gpu_check.sh --prepare [PYTHON_VERSION]   # wheels → bench/gpu_wheels/ (git-ignored;
#                                                        # default 3.12, the GPU image's Python)
#   bash bench/gpu_check.sh                              # on the GPU machine, from the repo root
#   bash bench/gpu_check.sh --install-only               # only the offline install (checked on CPU)
#
# With the device tool: carry ["bench/gpu_wheels"]; the results are copied into $OUT when it is set.
# torch is never installed from the wheels: the machine's CUDA build is used as it is
# (--system-site-packages), and pip may only add what is missing (--no-index).
set -euo pipefail
cd "$(dirname "$0")/.."
WHEELS=bench/gpu_wheels
# What the server, the client and the OpenCLIP backend import that the GPU image lacks (its
# package list: the device tool's KINDS.md; it has torch, torchvision, numpy, opencv, httpx, timm,
# huggingface_hub, safetensors, regex, tqdm, msgpack, pyyaml, prometheus-client), plus the build
# backend for the editable installs (their isolated build sees only these). The offline install below fails loudly if one is missing.
REQUIREMENTS=(
    "setuptools>=77" wheel packaging
    fastapi starlette annotated-doc opentelemetry-api uvicorn
    pydantic pydantic-core pydantic-settings annotated-types typing-inspection typing-extensions
    python-dotenv ftfy wcwidth fastapi-offline "open_clip_torch>=3.3,<4"
)

if [ "${1:-}" = "--prepare" ]; then
    version=${2:-3.12}
    mkdir -p "$WHEELS"
    # --no-deps: the list above is the closure, so no torch (a multi-GB CUDA build) is fetched
    pip download --quiet --no-deps --only-binary=:all: --dest "$WHEELS" \
        --python-version "$version" --implementation cp \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
        --platform manylinux2014_x86_64 --platform any "${REQUIREMENTS[@]}"
    echo "prepared $(find "$WHEELS" -name '*.whl' | wc -l) wheels for Python $version in $WHEELS" \
        "($(du -sh "$WHEELS" | cut -f1)); carry $WHEELS to the GPU machine"
    exit 0
fi

if [ ! -d "$WHEELS" ]; then
    echo "no $WHEELS: run 'bash bench/gpu_check.sh --prepare' where PyPI is reachable, then carry it" >&2
    exit 2
fi
python3 -c "import torch" || { echo "no torch on this machine's python3" >&2; exit 2; }
# The machine's python3 may itself be a venv (the GPU image's is), whose packages a
# --system-site-packages venv would not see: a .pth file puts its site-packages behind ours.
IMAGE_SITE=$(python3 -c 'import site; print(site.getsitepackages()[0])')
VENV=${GPU_VENV:-/tmp/reward-gpu-venv}
python3 -m venv "$VENV"
# shellcheck disable=SC1091
source "$VENV/bin/activate"
echo "$IMAGE_SITE" >"$(python -c 'import site; print(site.getsitepackages()[0])')/gpu-image.pth"
python -c "import torch" || { echo "the venv does not see the image's torch" >&2; exit 2; }
pip install --quiet --no-index --find-links "$WHEELS" -e . -e ./client "open_clip_torch>=3.3,<4"
python - <<'PY'
import importlib, torch
from reward_service.backends.openclip_import import import_open_clip
for name in ("reward_service.app", "reward_client"):
    importlib.import_module(name)  # the install is complete: nothing missing offline
import_open_clip()  # as the backend imports it (a torchvision built for another torch is handled)
print("installed offline; torch", torch.__version__, "cuda", torch.version.cuda)
PY
if [ "${1:-}" = "--install-only" ]; then
    exit 0
fi

python - <<'PY'
import torch
assert torch.cuda.is_available(), "no CUDA device visible"
print("GPU:", torch.cuda.get_device_name(), "torch", torch.__version__)
PY
RESULTS=bench/results/gpu
timeout 290 python -m bench.run --quick --device cuda --seconds 1.5 --output "$RESULTS"
timeout 290 python -m bench.openclip_backends --quick --device cuda --seconds 1.5 --output "$RESULTS"
if [ -n "${OUT:-}" ]; then
    cp "$RESULTS"/*.json "$RESULTS"/*.png "$OUT"/ 2>/dev/null || true
fi
python - <<'PY'
import json
report = json.load(open("bench/results/gpu/bench.json"))
best = max(v["frames_per_s"] for v in report["in_process"].values())
print(f"SUMMARY gpu={report['machine'].get('gpu')} MineCLIP best in-process {best:.1f} frames/s; "
      + ", ".join(f"{k}={v:.2f}" for k, v in report["ratios"].items() if "roofline" not in k))
openclip = json.load(open("bench/results/gpu/openclip_backends.json"))
rows = openclip["vit_b16_240x320_in_process"]
print("SUMMARY OpenCLIP ViT-B-16 240x320 in-process frames/s: "
      + ", ".join(f"{k}={v['frames_per_s']:.1f}" for k, v in rows.items() if "frames_per_s" in v))
PY
