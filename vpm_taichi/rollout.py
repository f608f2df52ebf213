"""Batched rollouts of the glider + VPM: the state holder and the orchestration around the kernel.

`Simulator.rollout` advances B instances T steps in one kernel launch, the state arrays are
passed to Taichi once and updated in place, and the per-step loads come back in a
`RolloutResult`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np

from . import rollout_kernels as K
from .glider import NX, GliderParams
from .model import (
    PlateLayout,
    Ring,
    VPMParams,
    inverse_influence,
    lesp_critical,
    pair_positions,
    ring_pair,
    shed_washes,
)
from .pair_kernel import resolve as resolve_pair
from .rollout_kernels import LANES, rollout_kernel_for
from .runtime import runtime_dtype, runtime_fp, runtime_is_cpu


@dataclass(frozen=True)
class FeedbackLaw:
    """A time-varying linear feedback u_k = ū_k - H_k (x_k - x̄_k) applied inside rollouts.

    x_ref (≥T, 7) x̄_k, gains (≥T, 7) H_k, u_ref (≥T,) ū_k [rad/s]; row k acts at step k.
    """

    x_ref: np.ndarray
    gains: np.ndarray
    u_ref: np.ndarray

    def shifted(self, steps: int) -> FeedbackLaw:
        """The law from step `steps` on."""
        return FeedbackLaw(self.x_ref[steps:], self.gains[steps:], self.u_ref[steps:])


def _round_up(n: int, k: int) -> int:
    return -(-n // k) * k


def free_slots(vpm: VPMParams) -> int:
    """P: 2D disturbance + C wake slots, rounded up to the kernel's gather width."""
    return _round_up(2 * vpm.max_disturbance_pairs + vpm.wake_capacity, LANES)


@dataclass
class BatchState:
    """Full model state of B instances (paper: x = [x_g, r_w, Γ_B, Γ_W], plus counts and flags).

    glider (B, 7); gamma_bound (B, N_b); vortices (B, 4, P), rows x, z [m], Γ [m²/s] and
    the core r_c⁴ [m⁴] (views `vortex_x`, `vortex_z`, `vortex_gamma`), over P ≥ 2D + C slots:
    [0, 2D) the disturbance pairs (pair q at 2q (+Γ) and 2q+1 (-Γ), Γ = 0 once removed),
    [2D, 2D + wake_count) the wake, oldest first, and Γ = 0 beyond; wake_count (B,);
    disturbance_active (B, D); pairs (B, D, 6): each pair's drift velocity (x, z) [m/s],
    strength Γ₀ [m²/s], time since the wing cut it [s] (< 0: not cut), fade time [s] (< 0:
    never cut) and whether the drift is its whole velocity (columns `PAIR_*` of the kernel). The
    `wake_*` and `disturbance_*` properties are views into the slot ranges.
    """

    glider: np.ndarray
    gamma_bound: np.ndarray
    vortices: np.ndarray
    wake_count: np.ndarray
    disturbance_active: np.ndarray
    pairs: np.ndarray

    @classmethod
    def initial(
        cls, glider: np.ndarray, vpm: VPMParams, dtype: np.dtype, core_radius: float
    ) -> BatchState:
        """Still air, no wake, Γ = 0 everywhere; every slot has the wake core `core_radius`;
        `glider` is (7,) or (B, 7)."""
        xg = np.array(np.atleast_2d(glider), dtype=dtype)
        if xg.shape[1] != NX:
            raise ValueError(f"glider state must have {NX} entries, got {xg.shape[1]}")
        n, d = xg.shape[0], vpm.max_disturbance_pairs
        slots = free_slots(vpm)
        state = cls(
            glider=xg,
            gamma_bound=np.zeros((n, vpm.bound_vortices), dtype),
            vortices=np.concatenate(
                [np.zeros((n, 3, slots), dtype), np.full((n, 1, slots), core_radius**4, dtype)], 1
            ),
            wake_count=np.zeros(n, np.int32),
            disturbance_active=np.zeros((n, d), np.int32),
            pairs=np.zeros((n, d, K.N_PAIR), dtype),
        )
        state.pairs[..., K.PAIR_AGE] = -1.0  # not cut
        return state

    @property
    def batch(self) -> int:
        return self.glider.shape[0]

    @property
    def vortex_x(self) -> np.ndarray:
        return self.vortices[:, 0]

    @property
    def vortex_z(self) -> np.ndarray:
        return self.vortices[:, 1]

    @property
    def vortex_gamma(self) -> np.ndarray:
        return self.vortices[:, 2]

    @property
    def _wake0(self) -> int:
        return 2 * self.disturbance_active.shape[1]

    @property
    def wake_x(self) -> np.ndarray:
        return self.vortex_x[:, self._wake0 :]

    @property
    def wake_z(self) -> np.ndarray:
        return self.vortex_z[:, self._wake0 :]

    @property
    def wake_gamma(self) -> np.ndarray:
        return self.vortex_gamma[:, self._wake0 :]

    @property
    def disturbance_x(self) -> np.ndarray:
        return self.vortex_x[:, : self._wake0]

    @property
    def disturbance_z(self) -> np.ndarray:
        return self.vortex_z[:, : self._wake0]

    @property
    def disturbance_gamma(self) -> np.ndarray:
        return self.vortex_gamma[:, : self._wake0]

    def copy(self) -> BatchState:
        return BatchState(**{f.name: getattr(self, f.name).copy() for f in fields(self)})

    def tile(self, k: int) -> BatchState:
        """k copies of this state's single instance, as a batch of k."""
        if self.batch != 1:
            raise ValueError(f"tile needs a batch of 1, got {self.batch}")
        return BatchState(**{f.name: np.repeat(getattr(self, f.name), k, 0) for f in fields(self)})

    def inject_pair(
        self,
        center: tuple[float, float],
        direction: float,
        separation: float,
        gamma: float,
        core_radius: float,
        drift: float = 0.0,
        fade_time: float = 0.0,
        imposed: bool = False,
    ) -> None:
        """Add a counter-rotating pair (±Γ, separation d, core r_c) travelling along
        `direction` [rad] to every instance, in its first free slot. `drift` [m/s] along
        `direction` is added to the induced velocity, or is its whole velocity if `imposed`;
        once the wing cuts it, the pair fades out over `fade_time` [s] (0: removed at once,
        the paper's rule; < 0: never cut)."""
        free = self.disturbance_active == 0
        if not free.any(axis=1).all():
            raise ValueError("no free disturbance slot: raise model.max_disturbance_pairs")
        q = free.argmax(axis=1)
        plus, minus = pair_positions(center, direction, separation)
        rows = np.arange(self.batch)
        for slot, pos, g in ((2 * q, plus, gamma), (2 * q + 1, minus, -gamma)):
            self.vortex_x[rows, slot] = pos[0]
            self.vortex_z[rows, slot] = pos[1]
            self.vortex_gamma[rows, slot] = g
            self.vortices[rows, 3, slot] = core_radius**4
        self.disturbance_active[rows, q] = 1
        self.pairs[rows, q] = [
            drift * math.cos(direction),
            drift * math.sin(direction),
            gamma,
            -1.0,
            fade_time,
            float(imposed),
        ]

    def total_circulation(self) -> np.ndarray:
        """Σ Γ over bound, wake and live disturbance vortices, (B,)."""
        return self.gamma_bound.sum(axis=1) + self.vortex_gamma.sum(axis=1)


@dataclass
class WakeHistory:
    """Free vortices after each step: x, z, gamma (B, T, P) in the slots of `BatchState`,
    count (B, T) live wake vortices, disturbance_active (B, T, D)."""

    x: np.ndarray
    z: np.ndarray
    gamma: np.ndarray
    count: np.ndarray
    disturbance_active: np.ndarray

    @property
    def wake0(self) -> int:
        """First wake slot (the disturbance slots come first)."""
        return 2 * self.disturbance_active.shape[2]

    @classmethod
    def from_snapshots(cls, snap: np.ndarray, flags: np.ndarray) -> WakeHistory:
        return cls(snap[:, :, 0], snap[:, :, 1], snap[:, :, 2], flags[..., 0], flags[..., 1:])


@dataclass
class RolloutResult:
    """Per-step outputs of a rollout of B instances over T steps.

    traj (B, T+1, 7): x_g before each step and after the last; force (B, T, 2): F_w [N],
    world axes; moment (B, T): M_w about x_w [N m], nose-up; alpha (B, T) [rad]; shed (B, T):
    LEV shed flag; bound_circulation (B, T): ΣΓ_B; total_circulation (B, T): Σ of all Γ
    after the solve (Kelvin: 0); impulse (B, T, 2): Σ Γ_k (z_k, -x_k) [m³/s] per unit span.
    """

    traj: np.ndarray
    force: np.ndarray
    moment: np.ndarray
    alpha: np.ndarray
    shed: np.ndarray
    bound_circulation: np.ndarray
    total_circulation: np.ndarray
    impulse: np.ndarray
    wake: WakeHistory | None = None


class Simulator:
    """Glider + VPM rollouts for fixed settings (Δt, glider, model, precision).

    The precision is the Taichi runtime's default_fp (see `runtime.init`); the free-vortex
    pair is `vpm.pair_kernel` where it applies (`pair_kernel`).
    """

    def __init__(self, glider: GliderParams, vpm: VPMParams, dt: float) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.glider_params = glider
        self.vpm = vpm
        self.dt = dt
        self.dtype = runtime_dtype()
        self.layout = PlateLayout.build(vpm, glider.chord)
        kinv = inverse_influence(self.layout)
        # Columns zero-padded to a LANES multiple, for the kernel's vectorized mat-vec.
        self._kinv = np.zeros((*kinv.shape[:2], _round_up(kinv.shape[2], LANES)), self.dtype)
        self._kinv[:, :, : kinv.shape[2]] = kinv
        self._base_wash = shed_washes(self.layout).astype(self.dtype)
        rc = self.layout.core_radius
        #: The free-vortex pair this simulator's kernel uses, "fast" or "exact" (the mission's
        #: choice where it applies: f32 on the x64 CPU; see `pair_kernel.resolve`).
        self.pair_kernel = resolve_pair(vpm.pair_kernel, runtime_fp())
        params_type, self._kernel = rollout_kernel_for(runtime_fp(), self.pair_kernel)
        self._task_pad = K.CPU_TASK_PAD if runtime_is_cpu() else 1
        self._params = params_type(
            dt=dt,
            **{f.name: getattr(glider, f.name) for f in fields(GliderParams)},
            span=glider.span,
            panel_length=self.layout.panel_length,
            lev_s=self.layout.lev,
            tev_s=self.layout.tev,
            ref_s=self.layout.reference,
            bound_floor2=rc**2,
            shed_core4=rc**4,
            shed_fraction=vpm.shed_fraction,
            shed_floor=vpm.shed_floor_chords * glider.chord,
            shed_cap=vpm.shed_cap_chords * glider.chord,
            lev_clearance=math.sin(vpm.lev_min_angle),
            min_det_ratio=vpm.min_det_ratio,
            decay_factor=math.exp(-vpm.decay_rate * dt),
            decay_rate=vpm.decay_rate,
            encounter_step=vpm.encounter_step_chords * glider.chord,
            encounter_reach=vpm.encounter_reach_chords * glider.chord,
            encounter_wake=vpm.encounter_wake_chords * glider.chord,
            alpha_crit=vpm.alpha_crit,
            lesp_crit=lesp_critical(self.layout, vpm.alpha_crit),
            cut_offset=vpm.cut_offset_chords * glider.chord,
            n_bound=vpm.bound_vortices,
            max_wake=vpm.max_wake,
            encounter_reserve=vpm.encounter_reserve,
        )

    def with_settings(self, **vpm_overrides: object) -> Simulator:
        """A simulator with some model settings replaced."""
        return Simulator(self.glider_params, replace(self.vpm, **vpm_overrides), self.dt)

    def initial_state(self, glider: np.ndarray) -> BatchState:
        return BatchState.initial(glider, self.vpm, self.dtype, self.layout.core_radius)

    def inject(self, state: BatchState, ring: Ring) -> float:
        """Inject `ring` into every instance as its planar pair (`model.ring_pair`; core
        r_c, default the wake's); returns its Γ [m²/s]."""
        rc = self.layout.core_radius if ring.core_radius is None else ring.core_radius
        gamma, drift, fade, imposed = ring_pair(
            ring.model, ring.cut, ring.speed, ring.separation, rc
        )
        state.inject_pair(
            ring.center, ring.direction, ring.separation, gamma, rc, drift, fade, imposed
        )
        return gamma

    def rollout(
        self,
        state: BatchState,
        elevator_rate: np.ndarray | None = None,
        *,
        steps: int | None = None,
        kinematics: np.ndarray | None = None,
        feedback: FeedbackLaw | None = None,
        record_wake: bool = False,
    ) -> RolloutResult:
        """Advance `state` in place by T steps.

        elevator_rate: (B, T) or (T,) commands u = φ̇ [rad/s]; with `feedback`, they are added
        to the feedback law's command. Or `kinematics`: (B, T, 7) or (T, 7) prescribed glider
        states (the plate follows them, no dynamics).
        """
        n = state.batch
        if kinematics is not None:
            kin = np.ascontiguousarray(np.broadcast_to(kinematics, (n, *kinematics.shape[-2:])))
            kin = kin.astype(self.dtype)
            steps = kin.shape[1]
            u = np.zeros((n, steps), self.dtype)
        else:
            if elevator_rate is None:
                if steps is None:
                    raise ValueError("give elevator_rate, kinematics or steps")
                elevator_rate = np.zeros(steps)
            u = np.ascontiguousarray(
                np.broadcast_to(elevator_rate, (n, np.shape(elevator_rate)[-1])), self.dtype
            )
            steps = u.shape[1]
            kin = np.zeros((1, 1, NX), self.dtype)
        if feedback is not None:
            if len(feedback.gains) < steps:
                raise ValueError(f"feedback law covers {len(feedback.gains)} < {steps} steps")
            policy = np.concatenate(
                [feedback.x_ref[:steps], feedback.gains[:steps], feedback.u_ref[:steps, None]], 1
            ).astype(self.dtype)
        else:
            policy = np.zeros((1, 2 * NX + 1), self.dtype)
        self._check_state(state)
        ft = self.dtype
        slots = state.vortices.shape[2]
        n_pairs = state.disturbance_active.shape[1]
        rec = (n, steps) if record_wake else (1, 1)
        snap = np.zeros((*rec, 3, slots if record_wake else 1), ft)
        snap_flags = np.zeros((*rec, 1 + n_pairs), np.int32)
        traj = np.zeros((n, steps + 1, NX), ft)
        out = np.zeros((n, steps, K.N_OUT), ft)
        self._kernel(
            self._params,
            self._kinv,
            self._base_wash,
            state.glider,
            state.gamma_bound,
            state.vortices,
            state.wake_count,
            state.disturbance_active,
            state.pairs,
            u,
            policy,
            kin,
            traj,
            out,
            snap,
            snap_flags,
            np.zeros((n, 5, self._kinv.shape[2]), ft),
            np.zeros((n, 5, _round_up(self.vpm.bound_vortices, LANES)), ft),
            np.zeros((n, 2, slots), ft),
            kinematics is not None,
            self.vpm.wing_model == "vpm",
            self.vpm.merge_rule == "weighted",
            self.vpm.shed_offset == "convective",
            self.vpm.lev_criterion == "suction",
            record_wake,
            feedback is not None,
            self._task_pad,
        )
        return RolloutResult(
            traj=traj,
            force=out[..., [K.OUT_FX, K.OUT_FZ]],
            moment=out[..., K.OUT_MOMENT],
            alpha=out[..., K.OUT_ALPHA],
            shed=out[..., K.OUT_SHED].astype(np.int32),
            bound_circulation=out[..., K.OUT_BOUND_GAMMA],
            total_circulation=out[..., K.OUT_TOTAL_GAMMA],
            impulse=out[..., [K.OUT_IMPULSE_X, K.OUT_IMPULSE_Z]],
            wake=WakeHistory.from_snapshots(snap, snap_flags) if record_wake else None,
        )

    def _check_state(self, state: BatchState) -> None:
        expect = (self.vpm.bound_vortices, free_slots(self.vpm), self.vpm.max_disturbance_pairs)
        got = (
            state.gamma_bound.shape[1],
            state.vortices.shape[2],
            state.disturbance_active.shape[1],
        )
        if got != expect:
            raise ValueError(f"state was built for (N_b, P, D) = {got}, the model has {expect}")
        for f in fields(state):
            a = getattr(state, f.name)
            want = np.int32 if f.name in ("wake_count", "disturbance_active") else self.dtype
            if a.dtype != want or not a.flags.c_contiguous:
                raise ValueError(f"state.{f.name} must be C-contiguous {np.dtype(want).name}")


def concat(parts: list[RolloutResult]) -> RolloutResult:
    """Join consecutive rollouts of the same instances along time."""

    def join(name: str, items: list) -> np.ndarray:
        if name == "traj":  # each part repeats the previous part's final state
            return np.concatenate([items[0]] + [a[:, 1:] for a in items[1:]], axis=1)
        return np.concatenate(items, axis=1)

    out = {
        f.name: join(f.name, [getattr(p, f.name) for p in parts])
        for f in fields(RolloutResult)
        if f.name != "wake"
    }
    if parts[0].wake is not None:
        wakes = [p.wake for p in parts]
        out["wake"] = WakeHistory(
            **{
                f.name: join(f.name, [getattr(w, f.name) for w in wakes])
                for f in fields(WakeHistory)
            }
        )
    return RolloutResult(**out)
