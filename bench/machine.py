"""Which machine ran a benchmark: every report carries this, and the README says it per figure.

The same code is several times faster in bf16 on a CPU with AMX than on one without (where bf16 is
emulated), so a figure without its CPU's flags cannot be read; and runs on different CPU kinds
are kept side by side (:func:`cpu_kind` names their files) instead of overwriting each other.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import torch

from reward_service.backends.hardware import cpu_has_fast_bf16

# The flags that decide which kernels run: fp32 SIMD width, int8 dot products, bf16 units.
FLAGS = (
    "avx2",
    "fma",
    "avx512f",
    "avx512_vnni",
    "avx_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
)


def cpu_flags() -> dict[str, bool]:
    """The :data:`FLAGS` this CPU has (from /proc/cpuinfo; all False where it is absent)."""
    cpuinfo = Path("/proc/cpuinfo")
    text = cpuinfo.read_text() if cpuinfo.exists() else ""
    line = next((ln for ln in text.splitlines() if ln.startswith("flags")), "")
    present = set(line.partition(":")[2].split())
    return {flag: flag in present for flag in FLAGS}


def cpu_model() -> str:
    cpuinfo = Path("/proc/cpuinfo")
    text = cpuinfo.read_text() if cpuinfo.exists() else ""
    for line in text.splitlines():
        if line.startswith("model name"):
            return line.partition(":")[2].strip()
    return platform.processor() or platform.machine()


def cpu_kind(flags: dict[str, bool] | None = None) -> str:
    """``amx``, ``avx512`` or ``avx2``: the part of a results file's name that keeps runs on
    different CPU kinds apart.

    >>> cpu_kind({"amx_bf16": True, "avx512f": True})
    'amx'
    >>> cpu_kind({"amx_bf16": False, "avx512f": False})
    'avx2'
    """
    flags = cpu_flags() if flags is None else flags
    if flags.get("amx_bf16"):
        return "amx"
    return "avx512" if flags.get("avx512f") else "avx2"


def machine_facts(device: str = "cpu", threads: int | None = None) -> dict:
    """What a report records of the machine: CPU model, kind and flags, torch, threads, GPU."""
    flags = cpu_flags()
    facts: dict = {
        "cpu": cpu_model(),
        "cpu_kind": cpu_kind(flags),
        "cpu_flags": [flag for flag, present in flags.items() if present],
        "fast_bf16": cpu_has_fast_bf16(),
        "threads": threads if threads is not None else torch.get_num_threads(),
        "torch": torch.__version__,
        "device": device,
    }
    if device.startswith("cuda"):
        facts["gpu"] = torch.cuda.get_device_name()
    return facts


def describe(machine: dict) -> str:
    """One phrase for a README section: the CPU and whether bf16 is native on it.

    >>> describe({"cpu": "AMD EPYC", "cpu_flags": ["avx2", "fma"], "fast_bf16": False,
    ...           "threads": 2})
    'AMD EPYC, 2 threads (avx2, fma; bf16 emulated)'
    >>> describe({"threads": 2})  # a run from before the CPU was recorded
    'an unrecorded CPU, 2 threads'
    """
    if "cpu" not in machine:
        return f"an unrecorded CPU, {machine.get('threads', '?')} threads"
    bf16 = "bf16 native" if machine.get("fast_bf16") else "bf16 emulated"
    flags = ", ".join(machine.get("cpu_flags", [])) or "no listed SIMD flags"
    gpu = f", GPU {machine['gpu']}" if machine.get("gpu") else ""
    return f"{machine['cpu']}, {machine['threads']} threads ({flags}; {bf16}){gpu}"


def load_average() -> str:
    """``uptime``'s load averages (1, 5, 15 min): how busy the shared cores were around a run.

    >>> load_average().count(",")
    2
    """
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f}, {five:.2f}, {fifteen:.2f}"
