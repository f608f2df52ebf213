"""Taichi runtime set-up. Only the CLI and test fixtures call `init` (no side effects at import)."""

from __future__ import annotations

import contextlib
import sys
from typing import Literal

import numpy as np
import taichi as ti

Precision = Literal["f32", "f64"]
Arch = Literal["cpu", "cuda", "vulkan", "auto"]

#: "auto" is ti.gpu, which falls back to the CPU when no GPU backend starts.
_ARCHS = {"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan, "auto": ti.gpu}


class ArchUnavailable(RuntimeError):
    """The asked-for backend did not start (Taichi fell back to the CPU); str() is the line."""


def init(
    arch: Arch = "cpu",
    precision: Precision = "f32",
    threads: int | None = None,
    offline_cache: bool = True,
) -> None:
    """Start Taichi with default_fp = precision; the offline kernel cache on unless told.
    ArchUnavailable when "cuda" or "vulkan" was asked for and Taichi fell back to the CPU
    (it only warns): a run labelled with a GPU must have run on it."""
    kwargs: dict = {
        "default_fp": ti.f64 if precision == "f64" else ti.f32,
        "offline_cache": offline_cache,
        # A GPU Taichi cannot start warns twice (library not found, falling back) before
        # the one line below says so: quiet while it is tried.
        "log_level": ti.WARN if arch == "cpu" else ti.ERROR,
    }
    if threads is not None:
        kwargs["cpu_max_num_threads"] = threads
    with contextlib.redirect_stdout(sys.stderr):  # Taichi prints its arch banner
        ti.init(arch=_ARCHS[arch], **kwargs)
    ti.set_logging_level(ti.WARN)
    if arch in ("cuda", "vulkan") and ti.lang.impl.current_cfg().arch != _ARCHS[arch]:
        raise ArchUnavailable(f"--arch {arch}: Taichi cannot start it on this machine")


def runtime_dtype() -> np.dtype:
    """NumPy dtype matching the running Taichi default_fp."""
    return np.dtype(np.float64 if runtime_fp() == ti.f64 else np.float32)


def runtime_fp():
    """The running Taichi default_fp (ti.f32 or ti.f64)."""
    return ti.lang.impl.get_runtime().default_fp


def runtime_is_cpu() -> bool:
    """True when Taichi runs on the CPU backend."""
    return ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64)
