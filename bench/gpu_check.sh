#!/usr/bin/env bash
# The benchmark on a CUDA machine, in under 5 minutes, ending in one summary.
#   bash bench/gpu_check.sh            (from the repository root)
# Uses the machine's torch if it already has a CUDA build (GPU machines often have no internet),
# otherwise installs the CUDA wheel; then the project without touching that torch.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${GPU_VENV:-/tmp/reward-gpu-venv}
python3 -m venv --system-site-packages "$VENV"
# shellcheck disable=SC1091
source "$VENV/bin/activate"
if ! python -c "import torch, sys; sys.exit(not torch.cuda.is_available())" 2>/dev/null; then
    pip install --quiet "torch==2.13.0"        # PyPI's default Linux wheel is the CUDA build
fi
pip install --quiet -e . -e ./client 2>/dev/null || pip install --quiet --no-deps -e . -e ./client
python - <<'PY'
import torch
assert torch.cuda.is_available(), "no CUDA device visible"
print("GPU:", torch.cuda.get_device_name(), "torch", torch.__version__)
PY
timeout 290 python -m bench.run --quick --device cuda --seconds 1.5 --output bench/results/gpu
python - <<'PY'
import json
report = json.load(open("bench/results/gpu/bench.json"))
best = max(v["frames_per_s"] for v in report["in_process"].values())
print(f"SUMMARY gpu={report['machine'].get('gpu')} best in-process {best:.1f} frames/s; "
      + ", ".join(f"{k}={v:.2f}" for k, v in report["ratios"].items() if "roofline" not in k))
PY
