"""The numeric precision a network runs in: fp32, or bf16 where the hardware computes in it.

The supervised phase, the frozen encoder of the RL actors and the benchmarks all resolve
``auto`` here, once, so a cache key holds the precision that ran.
"""

from __future__ import annotations

import argparse

import torch

PRECISIONS = {"fp32": None, "bf16": torch.bfloat16}
AUTO = "auto"  # a precision setting resolved for the machine (resolve_precision)


def resolve_precision(precision: str, device: str = "cpu") -> str:
    """``auto``: bf16 where the hardware computes in it (a CUDA GPU that supports it; a CPU with
    AVX512-BF16 or AMX), else fp32; any other setting as it is. Elsewhere oneDNN emulates bf16:
    on 2 cores of an AVX2 EPYC (Zen 3) a mini training batch (32 at 96x96) took 50 s under
    bf16 autocast against 3.5 s in fp32 (measured), where an AVX512-BF16 CPU took 0.85 s. The
    specs resolve it on construction, so a cache key (and the run's ``pretrain_precision`` and
    ``rl_encoder_precision`` tags) hold what ran."""
    if precision != AUTO:
        return precision
    if device == "cuda":
        return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    native = (
        getattr(torch.cpu, name, lambda: False)() for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    )
    return "bf16" if any(native) else "fp32"


def add_precision_argument(parser: argparse.ArgumentParser, help: str, default: str | None = None) -> None:
    """``--precision``, one of ``PRECISIONS`` or ``auto`` (the tools resolve it as the stages do)."""
    parser.add_argument("--precision", choices=[*sorted(PRECISIONS), AUTO], default=default, help=help)
