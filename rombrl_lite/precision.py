"""Where and in what precision the dynamics models compute: the ``device``, ``fit_dtype`` and
``rollout_dtype`` settings.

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

``device`` ("cpu", the default; "cuda" or "cuda:N") is where the dynamics fit and the policy
search's simulated rollouts and scoring run (:func:`torch_device` checks it against the machine
before a run starts). MuJoCo, the real-environment collection and evaluation, the TRPO step and
everything a checkpoint holds stay on the CPU, and every random draw comes from the CPU
generators a CPU run uses (copied to the device), so a GPU run draws the same random numbers.
On a GPU, bf16 follows the GPU's support (``torch.cuda.is_bf16_supported``) instead of the
CPU's units. **The GPU path has not been run on a GPU**: it is held to the CPU path by tests on
the CPU only (tests/test_device.py).
"""

from __future__ import annotations

import contextlib
import functools
import re
import warnings

import torch

FIT_DTYPES = ("float32", "bfloat16", "auto")
ROLLOUT_DTYPES = FIT_DTYPES
_TORCH = {"float32": torch.float32, "bfloat16": torch.bfloat16}
#: The ``device`` setting's default: everything on the CPU.
DEFAULT_DEVICE = "cpu"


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
    warnings.warn(f"{setting}='bfloat16' needs native bf16 (a CPU with avx512_bf16 or "
                  f"amx_bf16, or a GPU that supports it); this one has none, so float32 is "
                  f"used", stacklevel=3)


def _has_bf16(device: torch.device) -> bool:
    return cpu_has_bf16() if device.type == "cpu" else torch.cuda.is_bf16_supported()


def effective(dtype: str, setting: str = "fit_dtype",
              device: str | torch.device = DEFAULT_DEVICE) -> str:
    """The precision a setting runs in on this CPU (or GPU ``device``): "float32" or
    "bfloat16"."""
    has_bf16 = _has_bf16(torch.device(device))
    if dtype == "auto":
        return "bfloat16" if has_bf16 else "float32"
    if dtype == "bfloat16" and not has_bf16:
        _warn_float32(setting)
        return "float32"
    return dtype


def torch_dtype(dtype: str, setting: str = "rollout_dtype",
                device: str | torch.device = DEFAULT_DEVICE) -> torch.dtype:
    """The torch dtype of :func:`effective`."""
    return _TORCH[effective(dtype, setting, device)]


_DEVICE = re.compile(r"cpu|cuda(:[0-9]+)?")


def check_device(device: str) -> str:
    """Return ``device`` if it is "cpu", "cuda" or "cuda:N", else raise a ValueError naming it
    (the setting's spelling; whether this machine has it is :func:`torch_device`'s check)."""
    if not isinstance(device, str) or not _DEVICE.fullmatch(device):
        raise ValueError(f"device must be 'cpu', 'cuda' or 'cuda:N', got {device!r}")
    return device


def torch_device(device: str) -> torch.device:
    """The torch.device of the ``device`` setting, checked against this machine: a ValueError
    naming the problem when it asks for a GPU that torch cannot see."""
    check_device(device)
    if device != "cpu":
        if not torch.cuda.is_available():
            build = "a CPU-only build" if torch.version.cuda is None else \
                f"built for CUDA {torch.version.cuda}"
            raise ValueError(f"device={device!r}: torch {torch.__version__} ({build}) sees no "
                             f"CUDA GPU on this machine (torch.cuda.is_available() is False); "
                             f"run with device='cpu'")
        index = torch.device(device).index
        if index is not None and index >= torch.cuda.device_count():
            raise ValueError(f"device={device!r}: this machine has "
                             f"{torch.cuda.device_count()} CUDA GPU(s)")
    return torch.device(device)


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


def fit_autocast(fit_dtype: str, device: str | torch.device = DEFAULT_DEVICE
                 ) -> contextlib.AbstractContextManager:
    """The context to compute one training cost on ``device`` in: bf16 autocast or nothing."""
    if effective(fit_dtype, device=device) == "bfloat16":
        return torch.autocast(torch.device(device).type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
