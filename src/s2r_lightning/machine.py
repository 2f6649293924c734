"""What machine a figure was measured on: the CPU's model and the flags that set pixel-update
speed. VMs often report a generic name ("Intel(R) Xeon(R) Processor"): the AMX / AVX-512 flags
tell Sapphire Rapids from an AMD EPYC without AVX-512."""

from __future__ import annotations

from typing import Any

BF16_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "amx_int8")


def cpu_info() -> dict[str, Any]:
    """{"model": name, "flags": the bf16-relevant flags present, "mkldnn_bf16": oneDNN's check}."""
    import torch

    model, flags = "unknown", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and model == "unknown":
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    return {"model": model, "flags": [f for f in BF16_FLAGS if f in flags],
            "mkldnn_bf16": bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())}


def cpu_label() -> str:
    """One line for tables: 'Intel(R) Xeon(R) Processor (amx_bf16, avx512_bf16, avx512f)'."""
    info = cpu_info()
    shown = [f for f in ("amx_bf16", "avx512_bf16", "avx512f") if f in info["flags"]]
    return f"{info['model']} ({', '.join(shown) if shown else 'no AVX-512'})"
