"""Test fixtures: Taichi on the CPU in float64 (physics is validated in f64)."""

import os

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "0")
os.environ.setdefault("TYPER_USE_RICH", "0")

import pytest  # noqa: E402

from vpm_taichi import runtime  # noqa: E402


@pytest.fixture(autouse=True)
def taichi_f64():
    """Every test starts on a CPU f64 runtime (a CLI test may have re-initialised it)."""
    import numpy as np
    import taichi as ti

    if not ti.lang.impl.get_runtime().prog or runtime.runtime_dtype() != np.float64:
        runtime.init("cpu", "f64")
    yield
