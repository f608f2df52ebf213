"""A minimal kernel for `vpm bench`'s ceiling row: the regularized pair gather alone.

It has the loop shape of the rollout kernel's pair loops (one instance per padded task, a
contiguous gather of N sources per target) and nothing else, so its pair rate bounds what the
rollout can reach on this machine with this Taichi code generator. Built per pair kind
("fast" or "exact", `pair_kernel.py`), like the rollout kernel.
"""

import functools

import taichi as ti

from .pair_kernel import PairKernel
from .rollout_kernels import free_velocity_for


@functools.cache
def pair_gather_for(pair_kernel: PairKernel):
    """The gather kernel with a resolved pair kind (`pair_kernel.resolve`)."""
    free_velocity = free_velocity_for(pair_kernel)

    @ti.kernel
    def pair_gather(
        vort: ti.types.ndarray(),  # (B, 4, N) sources x, z, Γ, r_c⁴
        vel: ti.types.ndarray(),  # (B, 2, N) out
        steps: ti.i32,
        task_pad: ti.template(),
    ):
        n_inst = vort.shape[0]
        n = vort.shape[2]
        for k in range(n_inst * task_pad):
            if k % task_pad == 0:
                b = k // task_pad
                for _ in range(steps):
                    for i in range(n):
                        v = free_velocity(b, vort[b, 0, i], vort[b, 1, i], vort, n)
                        vel[b, 0, i] = v[0]
                        vel[b, 1, i] = v[1]

    return pair_gather
