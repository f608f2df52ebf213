; The regularized vortex pair's g/√s in float32 with LLVM fast-math flags, for Taichi's CPU
; (x64) backend. Source of the shipped pair_kernel.bc: `python -m vpm_taichi.pair_kernel
; --build` assembles it with LLVM 14's llvm-as (Taichi 1.7.4's LLVM 15 reads that bitcode);
; pair_kernel.py explains the linking, and why the whole g/√s is in here.
;
; vpm_pair_f32(g, s, out): *out = *g / sqrt(*s), for s = r_c⁴ + r⁴ > 0 (a normal float:
; s = 0, a denormal s or s = inf give NaN or inf). In `free_velocity`, g = Γ_j and the
; caller multiplies by the separation: f = Γ / √(r_c⁴ + r⁴).
;
; What runs: `fast` (nnan ninf nsz arcp contract afn reassoc) on the square root and the
; divide lets the X86 back end rewrite g / sqrt(s) as g · rsqrt(s) from the hardware
; estimate e (vrsqrtps / vrsqrtss, |relative error| ≤ 1.5·2⁻¹²; vrsqrt14ps on zmm, ≤ 2⁻¹⁴)
; and one Newton–Raphson step with a fused multiply-add, y = -½ e (s e² - 3), instead of a
; square root and a divide (both on the one divide/sqrt unit). The loop vectorizer sees the
; target-independent llvm.sqrt and fdiv once this is inlined, and widens them like any
; others; the rewrite happens in instruction selection, after vectorization.
;
; Accuracy: the Newton step squares the estimate's error, 1.5 (1.5·2⁻¹²)² = 2.0e-7, plus a
; few roundings of 2⁻²⁴: |out / (g/√s) - 1| ≤ 4.5e-7 on any x86-64 CPU (measured here,
; every float32 mantissa at both exponent parities: 2.7e-7; the exact f32 pair's own error
; is ≤ 1.2e-7). tests/test_pair_kernel.py measures it.
;
; Arguments are pointers: Taichi passes a bitcode function the addresses of local variables
; (its ExternalFuncCallStmt lowers each argument to its alloca); once inlined, SROA turns the
; loads and the store back into registers.

source_filename = "pair_kernel.ll"
target datalayout = "e-m:e-p270:32:32-p271:32:32-p272:64:64-i64:64-f80:128-n8:16:32:64-S128"

define void @vpm_pair_f32(float* nocapture readonly %g, float* nocapture readonly %s, float* nocapture writeonly %out) #0 {
  %gv = load float, float* %g, align 4
  %sv = load float, float* %s, align 4
  %root = call fast float @llvm.sqrt.f32(float %sv)
  %f = fdiv fast float %gv, %root
  store float %f, float* %out, align 4
  ret void
}

declare float @llvm.sqrt.f32(float)

; No target-cpu or target-features: the helper inherits the kernel's (the JIT compiles kernel
; bodies for the host) and is inline-compatible with any caller.
attributes #0 = { alwaysinline argmemonly mustprogress nofree norecurse nosync nounwind willreturn }
