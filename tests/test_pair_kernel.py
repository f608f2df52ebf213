"""The fast f32 pair helper (`pair_kernel.py`): its bitcode is its source, its accuracy against
the exact pair, an f32 rollout with it against the exact f32 rollout, and f64 untouched."""

import numpy as np
import pytest
import taichi as ti

from vpm_taichi import pair_kernel, runtime
from vpm_taichi.bench import sample_inputs
from vpm_taichi.glider import GliderParams
from vpm_taichi.model import VPMParams
from vpm_taichi.rollout import Simulator
from vpm_taichi.rollout_kernels import rollout_kernel_for

#: |fast / (g/√s) - 1|: the estimate's architectural 1.5·2⁻¹², squared by the Newton step,
#: plus roundings (see pair_kernel.ll); the exact f32 pair (two correct roundings) ≤ 1.2e-7.
FAST_BOUND = 4.5e-7
EXACT_BOUND = 1.2e-7


def test_shipped_bitcode_is_what_llvm_as_makes_of_the_source():
    exe = pair_kernel.find_llvm_as()
    if exe is None:
        pytest.skip(f"no llvm-as of LLVM {pair_kernel.LLVM_MAJOR} on PATH")
    assert pair_kernel.assemble(exe) == pair_kernel.BC_PATH.read_bytes(), (
        "pair_kernel.bc is stale: python -m vpm_taichi.pair_kernel --build"
    )


def _pairs(kind: str, g: np.ndarray, s: np.ndarray) -> np.ndarray:
    """g/√s by the `kind` pair, in rows of a (B, N) gather-like loop (vector body and tail)."""
    pair = pair_kernel.pair_func(kind)

    @ti.kernel
    def run(g: ti.types.ndarray(), s: ti.types.ndarray(), out: ti.types.ndarray()):
        for b in range(g.shape[0]):
            for j in range(g.shape[1]):
                out[b, j] = pair(g[b, j], s[b, j])

    out = np.zeros_like(g)
    run(g, s, out)
    return out


def _rel_err(got: np.ndarray, g: np.ndarray, s: np.ndarray) -> float:
    ref = g.astype(np.float64) / np.sqrt(s.astype(np.float64))
    return float(np.max(np.abs(got / ref - 1.0)))


def test_fast_pair_is_within_its_bound_of_the_exact_pair():
    runtime.init("cpu", "f32")
    assert pair_kernel.resolve("fast", ti.f32) == "fast"
    # Every float32 mantissa at both exponent parities (the estimate depends on nothing else),
    # in rows of 1021 (a vector body and a scalar tail each row).
    s = np.arange(2**24, dtype=np.uint32) + np.uint32(127 << 23)  # [1, 4)
    s = s.view(np.float32)[: 2**24 // 1021 * 1021].reshape(-1, 1021)
    g = np.ones_like(s)
    err = {k: _rel_err(_pairs(k, g, s), g, s) for k in ("fast", "exact")}
    assert err["fast"] <= FAST_BOUND and err["exact"] <= EXACT_BOUND, err
    # The range the model meets and more: the wake's tiny cores (r_c⁴ ~ 1e-11 m⁴), a ring's
    # cores, far vortices (r⁴ up to 1e12 m⁴), either sign of Γ and Γ = 0 (padding slots).
    rng = np.random.default_rng(0)
    s = (10.0 ** rng.uniform(-30, 30, (512, 509))).astype(np.float32)
    g = (rng.choice([-1, 1], s.shape) * 10.0 ** rng.uniform(-6, 2, s.shape)).astype(np.float32)
    err = {k: _rel_err(_pairs(k, g, s), g, s) for k in ("fast", "exact")}
    assert err["fast"] <= FAST_BOUND and err["exact"] <= EXACT_BOUND, err
    g[:, ::7] = 0.0
    assert np.all(_pairs("fast", g, s)[:, ::7] == 0.0)


def test_fast_f32_rollout_agrees_with_the_exact_f32_rollout_within_f32_noise():
    """30 steps of 16 noisy hard pull-ups (148 LEVs shed): the fast pair keeps every shedding
    decision and moves the f32 rollout at most 2x as far from the f64 one as f32 rounding
    does on its own (measured: 1.3x)."""
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 7.0, 0.0, 0.0])
    xb, u = sample_inputs(x0, np.full(30, -6.0), 16, seed=3)
    runtime.init("cpu", "f64")
    ref = _rollout("exact", xb, u)
    runtime.init("cpu", "f32")
    exact, fast = _rollout("exact", xb, u), _rollout("fast", xb, u)
    assert fast.shed.any() and np.array_equal(fast.shed, exact.shed)
    for name in ("traj", "force", "moment"):
        r = getattr(ref, name)
        axes = tuple(range(r.ndim - 1)) if name == "traj" else None
        noise = np.abs(getattr(exact, name) - r).max(axis=axes)  # f32 rounding
        moved = np.abs(getattr(fast, name) - r).max(axis=axes)
        floor = 1e-7 * np.abs(r).max(axis=axes)
        assert np.all(moved <= 2.0 * noise + floor), (name, moved, noise)


def _rollout(kind: str, xb: np.ndarray, u: np.ndarray):
    sim = Simulator(GliderParams(), VPMParams(pair_kernel=kind), 0.01)
    want = "fast" if kind == "fast" and runtime.runtime_dtype() == np.float32 else "exact"
    assert sim.pair_kernel == want
    return sim.rollout(sim.initial_state(xb), u)


def test_gpu_and_arm_archs_take_the_exact_pair(monkeypatch):
    for arch in (ti.cuda, ti.vulkan, ti.arm64):
        cfg = type("Cfg", (), {"arch": arch})()
        monkeypatch.setattr(ti.lang.impl, "current_cfg", lambda cfg=cfg: cfg)
        assert pair_kernel.resolve("fast", ti.f32) == "exact"


def test_float64_always_takes_the_exact_pair():
    assert pair_kernel.resolve("fast", ti.f64) == "exact"
    assert rollout_kernel_for(ti.f64, "fast") is rollout_kernel_for(ti.f64, "exact")
    assert Simulator(GliderParams(), VPMParams(), 0.01).pair_kernel == "exact"
    with pytest.raises(ValueError, match="pair_kernel"):
        pair_kernel.resolve("quick", ti.f32)  # type: ignore[arg-type]
