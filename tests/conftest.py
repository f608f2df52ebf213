"""Test fixtures: Taichi on the CPU in float64 (physics is validated in f64)."""

import os

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
os.environ.setdefault("TYPER_USE_RICH", "0")

import pytest  # noqa: E402

from vpm_taichi import runtime  # noqa: E402


@pytest.fixture(autouse=True)
def taichi_runtime(request):
    """Every test starts on a CPU f64 runtime (a CLI test may have re-initialised it); one
    marked `f32` on f32, as `vpm fly` flies (the flights of SITL tests: 1.7× faster)."""
    import numpy as np
    import taichi as ti

    f32 = request.node.get_closest_marker("f32") is not None
    dtype = np.float32 if f32 else np.float64
    if not ti.lang.impl.get_runtime().prog or runtime.runtime_dtype() != dtype:
        runtime.init("cpu", "f32" if f32 else "f64")
    yield
