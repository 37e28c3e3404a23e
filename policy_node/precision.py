"""Where and in what arithmetic the networks run: the device ('auto' = CUDA when present) and the precision of
the convolutions ('auto' = bf16 on CPUs with native bf16, fp32 elsewhere). Pure torch."""

from __future__ import annotations

import torch


PRECISIONS = ("auto", "fp32", "bf16")


def cpu_has_native_bf16() -> bool:
    """True when the CPU computes bf16 natively (AMX or AVX512-BF16), where bf16 convolutions are ~2.5x faster."""
    for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        check = getattr(torch.cpu, name, None)
        try:
            if check is not None and check():
                return True
        except Exception:  # private helpers: absent or failing on some builds
            pass
    return False


def resolve_precision(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype for `precision` on `device`, or None for plain fp32.

    'auto' = bf16 on CPUs with native bf16, fp32 elsewhere (CUDA included: fast enough, and exact).
    Weights, optimizer state, the loss and the rotations stay fp32 either way; bf16 only runs the trunk's
    convolutions (Q values keep about 3 significant digits).
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "fp32":
        return None
    if precision == "bf16":
        return torch.bfloat16
    return torch.bfloat16 if device.type == "cpu" and cpu_has_native_bf16() else None


def autocast(device: torch.device, dtype: torch.dtype | None):
    """torch.autocast for `dtype`, disabled when dtype is None."""
    return torch.autocast(device_type=device.type, dtype=dtype or torch.float32, enabled=dtype is not None)


def resolve_device(name: str) -> torch.device:
    """'auto' -> CUDA when present, else CPU; otherwise the named device (an error if unavailable)."""
    if name in ("", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} requested but CUDA is not available")
    return device
