"""What the machine can do fast, for ``dtype="auto"``.

bfloat16 is several times faster than float32 for the image encoder on CPUs with AMX /
AVX-512-BF16 and on CUDA GPUs with bf16 support, at a documented cost in fidelity (probabilities
within 1e-2 of float32; README "Precision"). Elsewhere bf16 is emulated and slower, so ``auto``
means float32 there.
"""

from __future__ import annotations

import functools
from pathlib import Path

import torch

from ..errors import InvalidInputError
from ..options import check_precision


@functools.cache
def cpu_has_fast_bf16() -> bool:
    """AMX-BF16 or AVX512-BF16 present (torch's own probe, else /proc/cpuinfo)."""
    try:
        capability = torch._C._cpu._get_cpu_capability()
        return bool(capability.get("amx_bf16") or capability.get("avx512_bf16"))
    except (AttributeError, RuntimeError):
        cpuinfo = Path("/proc/cpuinfo")
        flags = cpuinfo.read_text() if cpuinfo.exists() else ""
        return "amx_bf16" in flags or "avx512_bf16" in flags


def auto_dtype(device: torch.device | str) -> str:
    """The fastest dtype within the documented fidelity bound on ``device``."""
    device = torch.device(device)
    if device.type == "cuda":
        return "bfloat16" if torch.cuda.is_bf16_supported() else "float16"
    return "bfloat16" if cpu_has_fast_bf16() else "float32"


def resolve_precision(device: torch.device | str, dtype: str) -> tuple[torch.device, str]:
    """The device and concrete dtype to run on, refusing what cannot run (the one check the
    engine and the settings share: :func:`~reward_service.options.check_precision` for the
    rules, plus whether this machine has CUDA).

    Raises:
        UnknownOptionError: an unknown dtype or device type.
        InvalidInputError: CUDA asked for but absent, or float16 off CUDA.
    """
    device = torch.device(device)
    check_precision(device.type, dtype)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise InvalidInputError("device 'cuda' requested but CUDA is not available")
    return device, auto_dtype(device) if dtype == "auto" else dtype
