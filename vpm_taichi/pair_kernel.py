"""The regularized vortex pair's g/√s: exact, or as fast-math LLVM bitcode (f32 on the CPU).

Why. Every free-vortex velocity sums f = Γ / √(r_c⁴ + r⁴) over sources (`rollout_kernels.
free_velocity`): one square root and one divide per pair, both on the one divide/sqrt unit,
which bounds the exact gather at ~2.5 G pairs per CPU-second on this machine (DESIGN.md
"Performance facts"). Taichi's fast-math sets only reassoc/ninf/nsz, so LLVM never trades
them for the reciprocal-square-root estimate and a Newton step.

What. `pair_kernel.ll` (shipped with its assembled `pair_kernel.bc`) defines
`vpm_pair_f32(g, s, out)`: *out = *g / sqrt(*s) with `fast` flags. Linked into a kernel, the
X86 back end emits vrsqrtps + one Newton–Raphson step (FMA) + a multiply for it. Relative
error ≤ 4.5e-7 against the exact g/√s (from the estimate's architectural bound; measured on
this CPU over every float32 mantissa and 60 decades of s: 2.7e-7); the exact f32 pair is
within 1.2e-7. `tests/test_pair_kernel.py` measures both, and the shipped .bc against its
source.

How it is linked. `SourceBuilder.from_file(pair_kernel.bc)` makes a bitcode call: Taichi
links the module into the kernel's (once per task) and passes the addresses of local
variables, which is why the arguments must be locals and `out` is an argument. The helper is
`alwaysinline` and carries no target attributes, so it inlines into the host-compiled kernel;
SROA then turns the loads and the store back into registers, the loop vectorizer widens
llvm.sqrt and the fdiv to <8 x float> with the rest of the gather loop, and instruction
selection rewrites fdiv(g, sqrt(s)) into the estimate. The whole g/√s stays in the helper:
returning 1/√s and multiplying by g in Taichi leaves InstCombine an fdiv it folds back to
the exact divide. (Machine code checked in the live JIT memory with perf and gdb, not with
`print_kernel_asm`, which shows another compile.)

When. Only float32 on the x64 CPU backend: `resolve("fast", fp)` is "exact" for float64
(the NumPy cross-check holds to 1e-10, bit for bit unchanged) and for every other arch (GPUs
have their own fast reciprocal square root, and Taichi links bitcode for x64 and CUDA only).
`VPMParams.pair_kernel` (mission `model.pair_kernel`) chooses; "exact" forces the exact pair.

Measured (README "Performance"; interleaved A/B on this shared 2-core VM): it pays where a
gather is long. Per CPU-second, the ceiling kernel's gather of N sources per target: N = 1024
3.3–3.8 G pairs against 2.4–2.6 exact (1.4×), N = 256 3.5 against 2.5, N = 64 (the ceiling
row) 2.5 against 2.5. The rollout's gathers run over ≤ 96 slots, where the per-target work
(horizontal sums, tails) outweighs the divider the exact pair waits on: B = 256 and 1024
rollouts gain 1–4%, within this machine's noise. The instances-in-lanes layout (issue 12)
gathers long; this is its building block.

Build. `python -m vpm_taichi.pair_kernel --build` reassembles the .bc from the .ll with LLVM
14's llvm-as (`--check` only compares). Taichi's offline cache keys a kernel by the helper's
path and name, not its bytes: after changing the .ll, clear the cache (`ti.cache.clean` or
its folder) or cached kernels keep the old helper.
"""

from __future__ import annotations

import argparse
import functools
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Literal

import taichi as ti

PairKernel = Literal["fast", "exact"]

LL_PATH = Path(__file__).with_name("pair_kernel.ll")
BC_PATH = Path(__file__).with_name("pair_kernel.bc")
FUNCTION = "vpm_pair_f32"
#: The shipped bitcode is LLVM 14's (Taichi 1.7.4 links it with its LLVM 15).
LLVM_MAJOR = 14


@ti.func
def exact_pair(g, s):
    """g / √s in the runtime's float type, correctly rounded square root and divide."""
    return g / ti.sqrt(s)


def fast_supported(fp) -> bool:
    """True where the bitcode helper applies: float32 on the x64 CPU backend."""
    return fp == ti.f32 and ti.lang.impl.current_cfg().arch == ti.x64


def resolve(pair_kernel: PairKernel, fp) -> PairKernel:
    """The pair used for `pair_kernel` at float type `fp` on the running arch."""
    if pair_kernel not in ("fast", "exact"):
        raise ValueError(f"pair_kernel must be 'fast' or 'exact', got {pair_kernel!r}")
    return "fast" if pair_kernel == "fast" and fast_supported(fp) else "exact"


@functools.cache
def pair_func(pair_kernel: PairKernel):
    """The `@ti.func (g, s) -> g/√s` for a resolved pair kind (see `resolve`)."""
    if pair_kernel == "exact":
        return exact_pair
    if not fast_supported(ti.lang.impl.get_runtime().default_fp):
        raise ValueError("the fast pair is float32 on the x64 CPU backend only")
    lib = ti.lang.source_builder.SourceBuilder.from_file(str(BC_PATH))
    call = getattr(lib, FUNCTION)

    @ti.func
    def fast_pair(g, s):
        """g / √s by the bitcode helper (rsqrt estimate + Newton step, ≤ 4.5e-7 relative)."""
        gg = ti.cast(g, ti.f32)  # bitcode calls take local variables (passed by address)
        ss = ti.cast(s, ti.f32)
        f = ti.cast(0.0, ti.f32)
        call(gg, ss, f)
        return f

    return fast_pair


def find_llvm_as() -> str | None:
    """An llvm-as of LLVM 14 on PATH (llvm-as-14 first), or None."""
    for name in (f"llvm-as-{LLVM_MAJOR}", "llvm-as"):
        exe = shutil.which(name)
        if exe is None:
            continue
        out = subprocess.run([exe, "--version"], capture_output=True, text=True).stdout
        if f"LLVM version {LLVM_MAJOR}." in out:
            return exe
    return None


def assemble(llvm_as: str) -> bytes:
    """The bitcode llvm-as makes from pair_kernel.ll (deterministic: the .ll names its
    source_filename)."""
    done = subprocess.run(
        [llvm_as, str(LL_PATH), "-o", "-"], capture_output=True, check=False, cwd=LL_PATH.parent
    )
    if done.returncode != 0:
        raise RuntimeError(f"{llvm_as} failed: {done.stderr.decode(errors='replace')}")
    return done.stdout


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m vpm_taichi.pair_kernel",
        description="Rebuild (or check) pair_kernel.bc from pair_kernel.ll with LLVM 14's llvm-as.",
    )
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--build", action="store_true", help="write pair_kernel.bc")
    group.add_argument("--check", action="store_true", help="exit 1 if it differs")
    parser.add_argument("--llvm-as", default=None, help="llvm-as to use (default: search PATH)")
    args = parser.parse_args(argv)
    exe = args.llvm_as or find_llvm_as()
    if exe is None:
        print(f"no llvm-as of LLVM {LLVM_MAJOR} on PATH (give --llvm-as)", file=sys.stderr)
        return 2
    bc = assemble(exe)
    if args.build:
        BC_PATH.write_bytes(bc)
        print(f"wrote {BC_PATH} ({len(bc)} bytes) with {exe}")
        return 0
    same = BC_PATH.exists() and BC_PATH.read_bytes() == bc
    print(f"{BC_PATH.name} {'matches' if same else 'differs from'} {LL_PATH.name} ({exe})")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
