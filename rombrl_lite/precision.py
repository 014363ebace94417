"""Reduced precision of the dynamics models: the ``fit_dtype`` and ``rollout_dtype`` settings.

``fit_dtype="bfloat16"`` runs the cost (forward pass, hence also the backward pass) of every
Adam and SGHMC step under ``torch.autocast("cpu", dtype=torch.bfloat16)``: the matrix products
run in bf16, while the weights, their gradients and the optimiser's and sampler's state stay
float32. ``rollout_dtype="bfloat16"`` stores the sampled models' weights in bf16 for the policy
search's simulated rollouts and scoring (predictions stay float32). Both are speed options, not
in the paper; environment.md reports what they do to the posterior and to the returns.

bf16 needs a CPU with native bf16 arithmetic (x86 flags ``avx512_bf16`` or ``amx_bf16``): without
it a bf16 product is emulated, ~45x slower than float32. ``"bfloat16"`` elsewhere falls back to
float32 and says so once; ``"auto"`` (the paper profile's default) is bfloat16 exactly where the
CPU has bf16 units, checked when the run starts (:func:`effective`), and float32 elsewhere.
"""

from __future__ import annotations

import contextlib
import functools
import warnings

import torch

FIT_DTYPES = ("float32", "bfloat16", "auto")
ROLLOUT_DTYPES = FIT_DTYPES
_TORCH = {"float32": torch.float32, "bfloat16": torch.bfloat16}


@functools.cache
def cpu_has_bf16() -> bool:
    """True when the CPU advertises native bf16 arithmetic (avx512_bf16 or amx_bf16)."""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line.split(":", 1)[1].split() for line in f
                          if line.startswith("flags")), [])
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


@functools.cache
def _warn_float32(setting: str) -> None:
    warnings.warn(f"{setting}='bfloat16' needs a CPU with native bf16 (avx512_bf16 or "
                  f"amx_bf16); this one has none, so float32 is used", stacklevel=3)


def effective(dtype: str, setting: str = "fit_dtype") -> str:
    """The precision a setting runs in on this CPU: "float32" or "bfloat16"."""
    if dtype == "auto":
        return "bfloat16" if cpu_has_bf16() else "float32"
    if dtype == "bfloat16" and not cpu_has_bf16():
        _warn_float32(setting)
        return "float32"
    return dtype


def torch_dtype(dtype: str, setting: str = "rollout_dtype") -> torch.dtype:
    """The torch dtype of :func:`effective`."""
    return _TORCH[effective(dtype, setting)]


@contextlib.contextmanager
def flush_denormals(on: bool):
    """Inside the block, denormal floats are flushed to zero (x86 FTZ/DAZ, this thread) when
    ``on``; off again after it (torch's default)."""
    if not on:
        yield
        return
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


def fit_autocast(fit_dtype: str) -> contextlib.AbstractContextManager:
    """The context to compute one training cost in: bf16 autocast or nothing."""
    if effective(fit_dtype) == "bfloat16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()
