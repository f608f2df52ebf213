"""Mission files: one typed configuration for glider, model and simulation, loaded from YAML.

Every key is checked: an unknown key, a wrong type or an out-of-range value raises
`MissionError` with a one-line message naming the key and the allowed range. Defaults are
those of DESIGN.md (the MIT "R1" glider, the paper's perch problem).

This module is the one place a mission becomes the runtime's settings: each section's
defaults are those of the frozen dataclass it builds (`GliderParams`, `VPMParams`,
`MPPIConfig`, `PerchSettings`, `PolicySettings`, `ControllerConfig`, `RelayConfig` with
`ElevatorCalibration`, `MocapConfig`), read from it here, and its builder method is the only
converter; below a mission nothing reads the pydantic sections again.

Hostile files are refused before YAML builds anything: a file over `MAX_BYTES`, one that is
not UTF-8 text, nesting deeper than `MAX_DEPTH`, or aliases that would expand to more than
`MAX_NODES` values (a "billion laughs" file of 1 KB). Every number must be finite and within
±`MAX_MAGNITUDE`; the messages quote at most a few dozen characters of the input.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Annotated, Literal, get_args, get_origin

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from .controller import ControllerConfig, PlannerSetup
from .glider import PHI, XDOT, ZDOT, GliderParams
from .hardware import ElevatorCalibration, MocapConfig, RelayConfig
from .model import Ring, VPMParams
from .mppi import MPPIConfig
from .perching import PerchSettings, PolicySettings
from .sitl import RingCannon, WorldConfig, WorldSetup

# The defaults, each written once: in the dataclass a section builds.
_GLIDER = GliderParams()
_VPM = VPMParams()
_MPPI = MPPIConfig()
_PERCH = PerchSettings()
_POLICY = PolicySettings()
_CONTROLLER = ControllerConfig()
_RELAY = RelayConfig()
_CAL = ElevatorCalibration()
_MOCAP = MocapConfig()
_WORLD = WorldConfig()

#: The shipped missions: package data (the top-level missions/ of the source tree links here).
MISSIONS_DIR = Path(__file__).resolve().parent / "missions_data"

Positive = Annotated[float, Field(gt=0)]


#: Limits checked before and while parsing (a mission file is a few hundred bytes).
MAX_BYTES = 256 * 1024
MAX_DEPTH = 16
MAX_NODES = 100_000
MAX_MAGNITUDE = 1e9


class MissionError(ValueError):
    """A mission that cannot be used; str() is the one-line message for the user, `key`
    the dotted key it is about (None when it is about the whole file)."""

    def __init__(self, message: str, key: str | None = None) -> None:
        super().__init__(message)
        self.key = key


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _numbers_are_numbers(cls, value: object, info: ValidationInfo) -> object:
        """A number field takes a number: pydantic read `mass: yes` as 1.0 and `dt: "0.01"`
        as 0.01 (a yes/no or a quoted string in a number's place is a typo)."""
        annotation = cls.model_fields[info.field_name].annotation
        numeric = annotation in (float, int)
        items = value if isinstance(value, (list, tuple)) else [value]
        if (numeric or get_origin(annotation) in (tuple, list)) and bool not in get_args(
            annotation
        ):
            for v in items:
                if isinstance(v, bool) or (
                    isinstance(v, (list, tuple)) and any(isinstance(x, bool) for x in v)
                ):
                    raise ValueError(f"must be a number, got {v!r}")
        if numeric and isinstance(value, str):
            raise ValueError(f"must be a number, got the string {value!r}")
        return value


class GliderSection(_Strict):
    """Glider constants [SI]; see `GliderParams`."""

    mass: Positive = _GLIDER.mass
    inertia: Positive = _GLIDER.inertia
    wing_area: Positive = _GLIDER.wing_area
    elevator_area: Positive = _GLIDER.elevator_area
    wing_arm: float = _GLIDER.wing_arm
    tail_arm: Positive = _GLIDER.tail_arm
    elevator_arm: Annotated[float, Field(ge=0)] = _GLIDER.elevator_arm
    chord: Annotated[float, Field(gt=0, le=2.0)] = _GLIDER.chord
    air_density: Positive = _GLIDER.air_density
    gravity: Annotated[float, Field(ge=0)] = _GLIDER.gravity
    elevator_min: Annotated[float, Field(ge=-math.pi / 2, le=0)] = _GLIDER.elevator_min
    elevator_max: Annotated[float, Field(ge=0, le=math.pi / 2)] = _GLIDER.elevator_max
    elevator_rate_max: Positive = _GLIDER.elevator_rate_max

    def params(self) -> GliderParams:
        return GliderParams(**self.model_dump())


class ModelSection(_Strict):
    """Vortex particle model settings; see `VPMParams`."""

    wing: Literal["vpm", "flat_plate"] = _VPM.wing_model
    bound_vortices: Annotated[int, Field(ge=2, le=200)] = _VPM.bound_vortices
    core_radius_chords: Annotated[float, Field(gt=0, le=0.5)] = _VPM.core_radius_chords
    shed_offset: Literal["convective", "fixed"] = _VPM.shed_offset
    shed_fraction: Annotated[float, Field(gt=0, le=1)] = _VPM.shed_fraction
    lev_criterion: Literal["suction", "alpha"] = _VPM.lev_criterion
    shed_floor_chords: Annotated[float, Field(gt=0, le=0.5)] = _VPM.shed_floor_chords
    shed_offset_chords: Annotated[float, Field(gt=0, le=0.5)] = _VPM.shed_offset_chords
    decay_rate: Annotated[float, Field(ge=0, lt=1)] = _VPM.decay_rate
    # degrees in the file, radians in the model (the round trip is exact for 15°)
    alpha_crit_deg: Annotated[float, Field(ge=0, le=90)] = math.degrees(_VPM.alpha_crit)
    max_wake_particles: Annotated[int, Field(ge=2, le=10000)] = _VPM.max_wake
    merge_rule: Literal["weighted", "mean"] = _VPM.merge_rule
    ref_chord_fraction: Annotated[float, Field(ge=0, le=1)] = _VPM.ref_chord_fraction
    max_disturbance_pairs: Annotated[int, Field(ge=1, le=16)] = _VPM.max_disturbance_pairs
    pair_kernel: Literal["fast", "exact"] = _VPM.pair_kernel

    def params(self) -> VPMParams:
        return replace(
            _VPM,
            bound_vortices=self.bound_vortices,
            core_radius_chords=self.core_radius_chords,
            shed_offset=self.shed_offset,
            shed_fraction=self.shed_fraction,
            lev_criterion=self.lev_criterion,
            shed_floor_chords=self.shed_floor_chords,
            shed_offset_chords=self.shed_offset_chords,
            decay_rate=self.decay_rate,
            alpha_crit=math.radians(self.alpha_crit_deg),
            max_wake=self.max_wake_particles,
            merge_rule=self.merge_rule,
            ref_chord_fraction=self.ref_chord_fraction,
            max_disturbance_pairs=self.max_disturbance_pairs,
            wing_model=self.wing,
            pair_kernel=self.pair_kernel,
        )


class SimulationSection(_Strict):
    """Integration and the open-loop flight of `vpm simulate`."""

    dt: Annotated[float, Field(gt=0, le=0.1)] = 0.01
    # the wake and loads of each step are kept for the log, ~23 kB a step: 100 000 is ~2.3 GB
    steps: Annotated[int, Field(ge=1, le=100_000)] = 77
    precision: Literal["f32", "f64"] = "f64"
    initial_state: tuple[float, float, float, float, float, float, float] = (
        0.0,
        0.0,
        0.0,
        0.0,
        7.0,
        0.0,
        0.0,
    )
    #: Piecewise-constant elevator rate: [[t_start [s], φ̇ [rad/s]], ...], sorted by time.
    elevator_rate_schedule: list[tuple[Annotated[float, Field(ge=0)], float]] = []

    @model_validator(mode="after")
    def _sorted(self) -> SimulationSection:
        times = [t for t, _ in self.elevator_rate_schedule]
        if times != sorted(times):
            raise ValueError("elevator_rate_schedule times must increase")
        return self


class DisturbanceSection(_Strict):
    """A vortex ring, planarized to a counter-rotating pair (paper §V); the defaults are
    `perch_disturbed.yaml`'s. Speed and separation from the offline characterization; where
    it is and when it is injected (`vpm simulate`, `vpm plan`; in `vpm fly` the simulated
    operator fires it at inject_time ± jitter, before launch if negative). The pressure
    sensor sits in its path; on a trigger the controller injects the pair at
    sensor_position + offset_from_sensor (the characterization)."""

    speed: Annotated[float, Field(gt=0, le=50)] = 7.5
    separation: Annotated[float, Field(gt=0, le=5)] = 0.28
    core_radius: Annotated[float, Field(gt=0, le=1)] = 0.021  # a = 0.15 R
    ring_model: Literal["paper_pair", "kelvin_ring"] = "kelvin_ring"  # see model.ring_pair
    cut: Literal["fade", "instant"] = "fade"  # cut by the wing: fade over d/U, or the paper's
    center: tuple[float, float] = (7.27, -0.38)
    direction_deg: float = 180.0  # head on, back along the approach
    inject_time: Annotated[float, Field(ge=-5, le=60)] = -0.15  # s after launch (< 0: before)
    sensor_position: tuple[float, float] = (6.97, -0.38)
    sensor_facing_deg: float = 0.0  # the sensor's outward normal (facing the oncoming ring)
    offset_from_sensor: tuple[float, float] = (0.061, 0.0)  # `vpm fly --characterize`

    def ring(self, center: tuple[float, float] | None = None) -> Ring:
        """The ring as the model takes it, centred at `center` (default: where it is fired)."""
        return Ring(
            center=tuple(self.center if center is None else center),
            direction=math.radians(self.direction_deg),
            separation=self.separation,
            speed=self.speed,
            core_radius=self.core_radius,
            model=self.ring_model,
            cut=self.cut,
        )

    def detected_ring(self) -> Ring:
        """The ring where the pressure trigger puts it: sensor + characterized offset."""
        return self.ring(
            (
                self.sensor_position[0] + self.offset_from_sensor[0],
                self.sensor_position[1] + self.offset_from_sensor[1],
            )
        )


State7 = tuple[float, float, float, float, float, float, float]
Weights7 = tuple[
    Annotated[float, Field(ge=0)],
    Annotated[float, Field(ge=0)],
    Annotated[float, Field(ge=0)],
    Annotated[float, Field(ge=0)],
    Annotated[float, Field(ge=0)],
    Annotated[float, Field(ge=0)],
    Annotated[float, Field(ge=0)],
]


class PlannerSection(_Strict):
    """MPPI (paper §IV-A): terminal cost J = (x_f − x_d)ᵀ Q (x_f − x_d) over the horizon."""

    horizon_steps: Annotated[int, Field(ge=1, le=10000)] = _PERCH.horizon_steps
    samples: Annotated[int, Field(ge=2, le=65536)] = _MPPI.samples
    iterations: Annotated[int, Field(ge=1, le=1000)] = _MPPI.iterations
    offline_iterations: Annotated[int, Field(ge=1, le=10000)] = _PERCH.offline_iterations
    temperature: Annotated[float, Field(gt=0)] = _MPPI.temperature  # λ
    noise_std: Annotated[float, Field(gt=0, le=100)] = _MPPI.noise_std  # σ [rad/s] per step
    noise_smoothing_steps: Annotated[int, Field(ge=1, le=1000)] = _MPPI.noise_smoothing_steps
    target_state: State7 = _PERCH.target_state  # x_d
    terminal_weights: Weights7 = _PERCH.terminal_weights  # diag Q
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = _MPPI.seed

    def mppi(self, samples: int | None = None) -> MPPIConfig:
        """MPPI's settings; `samples` overrides K (the in-flight replans')."""
        return MPPIConfig(
            samples=samples or self.samples,
            iterations=self.iterations,
            temperature=self.temperature,
            noise_std=self.noise_std,
            seed=self.seed,
            noise_smoothing_steps=self.noise_smoothing_steps,
        )


class PolicySection(_Strict):
    """Least-squares system synthesis and TVLQR (paper §IV-B)."""

    samples: Annotated[int, Field(ge=8, le=65536)] = _POLICY.samples  # K
    state_std: Weights7 = _POLICY.state_std  # Σ_x^½
    input_std: Annotated[float, Field(ge=0, le=100)] = _POLICY.input_std  # Σ_u^½ [rad/s]
    state_weights: Weights7 = _POLICY.state_weights  # diag Q_c
    final_weights: Weights7 = _POLICY.final_weights  # diag Q_f,c
    input_weight: Annotated[float, Field(gt=0)] = _POLICY.input_weight  # R_c
    # central-difference steps for θ, φ, ẋ, ż, θ̇ and u: each > 0 (0 divides by zero)
    fd_eps: tuple[
        Annotated[float, Field(gt=0, le=1)],
        Annotated[float, Field(gt=0, le=1)],
        Annotated[float, Field(gt=0, le=1)],
        Annotated[float, Field(gt=0, le=1)],
        Annotated[float, Field(gt=0, le=1)],
        Annotated[float, Field(gt=0, le=1)],
    ] = _POLICY.fd_eps

    def settings(self, samples: int | None = None) -> PolicySettings:
        """The synthesis settings; `samples` overrides K (the in-flight replans')."""
        return PolicySettings(**{**self.model_dump(), "samples": samples or self.samples})


class ControllerSection(_Strict):
    """The NMPC (paper §IV-C) and its estimator and safety limits."""

    rate_hz: Annotated[float, Field(ge=10, le=1000)] = _CONTROLLER.rate_hz
    replan_hz: Annotated[float, Field(ge=0.1, le=100)] = _CONTROLLER.replan_hz  # 1e-9: none
    planning_latency_s: Annotated[float, Field(gt=0, le=1)] = _CONTROLLER.planning_latency_s
    replan_iterations: Annotated[int, Field(ge=1, le=100)] = _CONTROLLER.replan_iterations
    min_replan_steps: Annotated[int, Field(ge=1, le=10000)] = _CONTROLLER.min_replan_steps
    replan_samples: Annotated[int, Field(ge=2, le=65536)] | None = None  # default: planner's
    replan_fit_samples: Annotated[int, Field(ge=8, le=65536)] | None = None  # default: policy's
    launch_speed: Annotated[float, Field(gt=0, le=30)] = _CONTROLLER.launch_speed
    safety_box: tuple[float, float, float, float] = _CONTROLLER.safety_box
    stale_mocap_s: Annotated[float, Field(gt=0, le=1)] = _CONTROLLER.stale_mocap_s
    # α-β-γ filter θ
    estimator_discount: Annotated[float, Field(gt=0, lt=1)] = _CONTROLLER.estimator_discount
    link_latency_s: Annotated[float, Field(ge=0, le=0.5)] = _CONTROLLER.link_latency_s
    # extrapolated by the estimator
    mocap_latency_s: Annotated[float, Field(ge=0, le=0.5)] = _CONTROLLER.mocap_latency_s
    trigger_threshold_pa: Annotated[float, Field(gt=0)] = _CONTROLLER.trigger_threshold_pa
    trigger_baseline_tau_s: Annotated[float, Field(gt=0)] = _CONTROLLER.trigger_baseline_tau_s

    def config(self) -> ControllerConfig:
        return ControllerConfig(**self.model_dump(exclude={"replan_samples", "replan_fit_samples"}))

    @model_validator(mode="after")
    def _box(self) -> ControllerSection:
        x0, x1, z0, z1 = self.safety_box
        if not (x0 < x1 and z0 < z1):
            raise ValueError(f"safety_box [x_min, x_max, z_min, z_max] is empty: {self.safety_box}")
        return self


Axis = Literal["+x", "-x", "+y", "-y", "+z", "-z"]


class MocapSection(_Strict):
    system: Literal["vicon", "optitrack", "qualisys", "vrpn", "mock"] = _MOCAP.system
    host: str = _MOCAP.host
    rigid_body: str = _MOCAP.rigid_body
    forward_axis: Axis = _MOCAP.forward_axis
    up_axis: Axis = _MOCAP.up_axis
    body_forward_axis: Axis = _MOCAP.body_forward_axis
    connect_timeout_s: Annotated[float, Field(gt=0, le=60)] = _MOCAP.connect_timeout_s

    def config(self) -> MocapConfig:
        return MocapConfig(**self.model_dump())

    @model_validator(mode="after")
    def _perpendicular(self) -> MocapSection:
        if self.forward_axis[-1] == self.up_axis[-1]:  # z would be ±x: no plane of motion
            raise ValueError(
                f"forward_axis {self.forward_axis} and up_axis {self.up_axis} are the same axis"
            )
        return self


class RelaySection(_Strict):
    port: str = _RELAY.port
    baud: Annotated[int, Field(ge=1200, le=2_000_000)] = _RELAY.baud
    channels: Annotated[int, Field(ge=1, le=8)] = _RELAY.channels
    elevator_channel: Annotated[int, Field(ge=1, le=8)] = _RELAY.elevator_channel
    neutral_us: Annotated[int, Field(ge=1000, le=2000)] = _CAL.neutral_us
    us_per_rad: Annotated[float, Field(gt=0)] = _CAL.us_per_rad
    reverse: bool = _CAL.reverse
    # The relay's PPM frame (22.5 ms, 8 channels) keeps its sync gap within [1000, 2000].
    min_us: Annotated[int, Field(ge=1000, le=2000)] = _CAL.min_us
    max_us: Annotated[int, Field(ge=1000, le=2000)] = _CAL.max_us
    ready_timeout_s: Annotated[float, Field(gt=0, le=30)] = _RELAY.ready_timeout_s

    def calibration(self) -> ElevatorCalibration:
        return ElevatorCalibration(
            self.neutral_us, self.us_per_rad, self.reverse, self.min_us, self.max_us
        )

    def config(self, port: str | None = None) -> RelayConfig:
        """The relay link's settings; `port` overrides the file's (the SITL's pty)."""
        return RelayConfig(
            port=self.port if port is None else port,
            baud=self.baud,
            channels=self.channels,
            elevator_channel=self.elevator_channel,
            ready_timeout_s=self.ready_timeout_s,
            calibration=self.calibration(),
        )

    @model_validator(mode="after")
    def _consistent(self) -> RelaySection:
        if self.elevator_channel > self.channels:
            raise ValueError(
                f"elevator_channel {self.elevator_channel} is beyond channels {self.channels}"
            )
        if not self.min_us <= self.neutral_us <= self.max_us:
            raise ValueError(
                f"neutral_us {self.neutral_us} must lie in [min_us, max_us] = "
                f"[{self.min_us}, {self.max_us}]"
            )
        return self


class HardwareSection(_Strict):
    mocap: MocapSection = MocapSection()
    relay: RelaySection = RelaySection()


class SitlSection(_Strict):
    """The simulated world of `backend: sim`.

    `ideal: true` is a regression diagnostic, not a world to report: every imperfection this
    section does not set explicitly is switched off (no launch variation, mocap noise or
    latency, link latency, operator jitter or pressure noise; the truth at the model's
    `simulation.dt`), and the controller's `link_latency_s` and `mocap_latency_s`, unless
    given, follow the world's. Set one key beside it to switch that imperfection on alone."""

    ideal: bool = False
    truth_dt: Annotated[float, Field(gt=0, le=0.1)] = _WORLD.truth_dt
    # the truth's N_w,max (None: model.max_wake_particles); scaled with 1/truth_dt it keeps
    # the wake's time span, e.g. 240 at 2.5 ms (README "How converged the SITL truth is")
    truth_max_wake_particles: Annotated[int, Field(ge=2, le=10000)] | None = (
        _WORLD.truth_max_wake_particles
    )
    launch_std: Weights7 = _WORLD.launch_std
    # a motion-capture system's noise is mm and mrad; 1e9 made every flight abort
    mocap_noise_m: Annotated[float, Field(ge=0, le=1.0)] = _WORLD.mocap_noise_m
    mocap_noise_rad: Annotated[float, Field(ge=0, le=1.0)] = _WORLD.mocap_noise_rad
    mocap_latency_s: Annotated[float, Field(ge=0, le=0.5)] = _WORLD.mocap_latency_s
    link_latency_s: Annotated[float, Field(ge=0, le=0.5)] = _WORLD.link_latency_s
    operator_jitter_s: Annotated[float, Field(ge=0, le=1)] = _WORLD.operator_jitter_s
    pressure_noise_pa: Annotated[float, Field(ge=0)] = _WORLD.pressure_noise_pa

    def config(self) -> WorldConfig:
        """The world's imperfections (`ideal` is already resolved into them)."""
        return WorldConfig(**self.model_dump(exclude={"ideal"}))


class Mission(_Strict):
    """A whole mission file."""

    name: str = "mission"
    glider: GliderSection = GliderSection()
    model: ModelSection = ModelSection()
    simulation: SimulationSection = SimulationSection()
    disturbance: DisturbanceSection | None = None
    planner: PlannerSection = PlannerSection()
    policy: PolicySection = PolicySection()
    backend: Literal["sim", "hardware"] = "sim"
    condition: Literal["undisturbed", "uncompensated", "compensated"] = "undisturbed"
    controller: ControllerSection = ControllerSection()
    hardware: HardwareSection = HardwareSection()
    sitl: SitlSection = SitlSection()

    @model_validator(mode="before")
    @classmethod
    def _ideal_world(cls, data: object) -> object:
        """Resolve `sitl.ideal` into explicit values, so a dumped mission re-parses the same."""
        if not isinstance(data, dict) or not isinstance(data.get("sitl"), dict):
            return data
        sitl = data["sitl"]
        try:  # as pydantic will read it: 1, "true", "yes" and "on" are true too
            ideal = TypeAdapter(bool).validate_python(sitl.get("ideal", False))
        except ValidationError:
            return data  # the field's own check names it
        if not ideal:
            return data
        sim = data.get("simulation")
        dt = sim.get("dt", SimulationSection().dt) if isinstance(sim, dict) else None
        ideal = {
            "truth_dt": dt if dt is not None else SimulationSection().dt,
            "launch_std": (0.0,) * 7,
            "mocap_noise_m": 0.0,
            "mocap_noise_rad": 0.0,
            "mocap_latency_s": 0.0,
            "link_latency_s": 0.0,
            "operator_jitter_s": 0.0,
            "pressure_noise_pa": 0.0,
        }
        sitl = {**ideal, **sitl}
        data = {**data, "sitl": sitl}
        ctrl = data.get("controller", {})
        if isinstance(ctrl, dict):  # the controller knows the world's latencies
            data["controller"] = {
                "link_latency_s": sitl["link_latency_s"],
                "mocap_latency_s": sitl["mocap_latency_s"],
                **ctrl,
            }
        return data

    def perch_settings(self) -> PerchSettings:
        """The pre-launch plan's settings (`vpm plan`, `vpm fly`)."""
        return PerchSettings(
            target_state=tuple(self.planner.target_state),
            terminal_weights=tuple(self.planner.terminal_weights),
            horizon_steps=self.planner.horizon_steps,
            offline_iterations=self.planner.offline_iterations,
            mppi=self.planner.mppi(),
            policy=self.policy.settings(),
        )

    def replan_settings(self) -> PerchSettings:
        """The in-flight replans' settings: the controller's sample counts where given."""
        c = self.controller
        return replace(
            self.perch_settings(),
            mppi=self.planner.mppi(c.replan_samples),
            policy=self.policy.settings(c.replan_fit_samples),
        )

    def world_setup(self) -> WorldSetup:
        """What the simulated world of `backend: sim` is built from."""
        d, relay = self.disturbance, self.hardware.relay
        cannon = None
        if d is not None:
            cannon = RingCannon(
                ring=d.ring(),
                inject_time=d.inject_time,
                sensor_position=tuple(d.sensor_position),
                sensor_facing=math.radians(d.sensor_facing_deg),
            )
        return WorldSetup(
            glider=self.glider.params(),
            vpm=self.model.params(),
            config=self.sitl.config(),
            launch_state=tuple(self.simulation.initial_state),
            calibration=relay.calibration(),
            elevator_channel=relay.elevator_channel,
            cannon=cannon,
        )

    def planner_setup(self) -> PlannerSetup:
        """What the planner process of a real-time flight is built from."""
        return PlannerSetup(
            glider=self.glider.params(),
            vpm=self.model.params(),
            dt=self.simulation.dt,
            settings=self.replan_settings(),
            x0=tuple(self.simulation.initial_state),
            iterations=self.controller.replan_iterations,
            min_replan_steps=self.controller.min_replan_steps,
        )


def _short(value: object, limit: int = 40) -> str:
    """repr(value), cut to `limit` characters: a message never renders the whole input."""
    r = repr(value)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def _location(loc: tuple) -> str:
    parts = [p if isinstance(p, int) else _short(p, 30).strip("'\"") for p in loc]
    return ".".join(str(p) for p in parts) or "(top level)"


_BOUNDS = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}


def _allowed_range(loc: tuple) -> list[str]:
    """The bounds declared on the field at `loc` (all of them, not only the one violated)."""
    model: type[BaseModel] | None = Mission
    info = None
    for part in loc:
        if model is None or not isinstance(part, str) or part not in model.model_fields:
            break
        info = model.model_fields[part]
        ann = info.annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    if info is None:
        return []
    return [
        f"{op} {getattr(m, k)}"
        for m in info.metadata
        for k, op in _BOUNDS.items()
        if getattr(m, k, None) is not None
    ]


def _tuple_length(loc: tuple) -> int | None:
    """How many values the fixed-length tuple field at `loc` takes (None: not one)."""
    model: type[BaseModel] | None = Mission
    ann = None
    for part in loc:
        if model is None or not isinstance(part, str) or part not in model.model_fields:
            return None
        ann = model.model_fields[part].annotation
        model = ann if isinstance(ann, type) and issubclass(ann, BaseModel) else None
    args = get_args(ann) if get_origin(ann) is tuple else ()
    return len(args) if args and Ellipsis not in args else None


def _one_line(err: ValidationError) -> str:
    e = err.errors()[0]
    where = _location(e["loc"])
    if e["type"] == "extra_forbidden":
        return f"{where}: unknown key"
    # a list of the wrong length: pydantic names the first missing index, or the item count
    loc = e["loc"][:-1] if e["type"] == "missing" and e["loc"] else e["loc"]
    if e["type"] in ("missing", "too_long") and isinstance(e.get("input"), list | tuple):
        n = _tuple_length(loc)
        if n is not None:
            return f"{_location(loc)}: needs {n} values, got {len(e['input'])}"
    msg = e["msg"].removeprefix("Value error, ")
    bounds = _allowed_range(e["loc"])
    if bounds and any(k in e.get("ctx", {}) for k in _BOUNDS):
        msg = "must be " + " and ".join(bounds)
    if e["type"] == "finite_number":
        msg = "must be a finite number"
    if e["type"] == "value_error" and isinstance(e.get("input"), dict):
        return f"{where}: {msg}"  # a section's own check: its message names the values
    sep = "; input" if ", got " in msg else ", got"  # pydantic's own text may say "got"
    return f"{where}: {msg}{sep} {_short(e.get('input'))}"


def _key(err: ValidationError) -> str | None:
    loc = err.errors()[0]["loc"]
    return ".".join(str(p) for p in loc) if loc else None


def shipped_missions() -> list[Path]:
    """The missions that ship with the package, by name."""
    return sorted(MISSIONS_DIR.glob("*.yaml"))


def resolve_path(path: str | Path) -> Path:
    """`path` as given; a bare name (no folder) that is not a file here is the shipped
    mission of that name (`MISSIONS_DIR`, `.yaml` optional). A path with a folder is never
    swapped for a shipped file: `typo/perch.yaml` must fail, not fly `perch.yaml`."""
    p = Path(path)
    if p.exists() or p.is_absolute() or p.parent != Path("."):
        return p
    for alt in (MISSIONS_DIR / p.name, MISSIONS_DIR / f"{p.name}.yaml"):
        if alt.is_file():
            return alt
    return p


def _check_numbers(data: object, source: str) -> None:
    """Every number finite and within ±MAX_MAGNITUDE, named by its dotted key (iterative:
    the depth is bounded by the caller, but a Python dict can be built by anyone)."""
    stack: list[tuple[tuple, object]] = [((), data)]
    while stack:
        loc, v = stack.pop()
        if isinstance(v, dict):
            if len(loc) >= MAX_DEPTH:
                raise MissionError(f"{source}: {_location(loc)}: nested deeper than {MAX_DEPTH}")
            stack.extend((loc + (k,), x) for k, x in v.items())
        elif isinstance(v, (list, tuple)):
            if len(loc) >= MAX_DEPTH:
                raise MissionError(f"{source}: {_location(loc)}: nested deeper than {MAX_DEPTH}")
            stack.extend((loc + (i,), x) for i, x in enumerate(v))
        elif isinstance(v, float) and not abs(v) <= MAX_MAGNITUDE:
            what = (
                "must be a finite number"
                if not math.isfinite(v)
                else (f"must be within ±{MAX_MAGNITUDE:g}")
            )
            key = ".".join(str(p) for p in loc)
            raise MissionError(f"{source}: {_location(loc)}: {what}, got {_short(v)}", key)
        elif isinstance(v, int) and not isinstance(v, bool) and abs(v) > 2**63:
            key = ".".join(str(p) for p in loc)
            raise MissionError(f"{source}: {_location(loc)}: integer too large", key)


def parse_mission(data: object, source: str = "mission") -> Mission:
    """Validate already-parsed YAML data."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise MissionError(f"{source}: expected a mapping of sections, got {type(data).__name__}")
    _check_numbers(data, source)
    try:
        mission = Mission.model_validate(data)
    except ValidationError as err:
        raise MissionError(f"{source}: {_one_line(err)}", _key(err)) from None
    except (RecursionError, TypeError, ValueError) as err:  # a structure pydantic cannot walk
        raise MissionError(f"{source}: cannot be read as a mission ({_short(str(err))})") from None
    _check_numbers(mission.model_dump(), source)  # strings such as "1e300" became numbers
    problems = physical_problems(mission)
    if problems:
        key = problems[0].split(" ", 1)[0]
        raise MissionError(f"{source}: {problems[0]}", key)
    return mission


def _check_yaml_shape(text: str, source: str) -> None:
    """Refuse deep nesting, alias bombs and a key given twice in one mapping (YAML keeps the
    last silently) from the YAML event stream, before anything is built: the parser is a
    state machine (no recursion), and the expanded size of each anchor is counted, so `*a`
    costs what it would expand to."""
    size: dict[str, int] = {}
    # per open collection: [anchor, expanded values so far, is a mapping, items, keys seen]
    open_: list[list] = []
    total = 0
    for ev in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            if len(open_) >= MAX_DEPTH:
                line = ev.start_mark.line + 1 if ev.start_mark else "?"
                raise MissionError(f"{source}: line {line}: nested deeper than {MAX_DEPTH}")
            open_.append([ev.anchor, 1, isinstance(ev, yaml.MappingStartEvent), 0, set()])
            continue
        key = None
        if isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            anchor, n = open_.pop()[:2]
        elif isinstance(ev, yaml.ScalarEvent):
            anchor, n, key = ev.anchor, 1, ev.value
        elif isinstance(ev, yaml.AliasEvent):
            if ev.anchor in (o[0] for o in open_):
                raise MissionError(
                    f"{source}: alias *{_short(ev.anchor, 20)[1:-1]} refers to itself"
                )
            anchor, n = None, size.get(ev.anchor, 1)
        else:
            continue
        if anchor is not None:
            size[anchor] = n
        total += n if not open_ else 0
        if open_:
            parent = open_[-1]
            parent[1] += n
            if parent[2]:  # a mapping's items alternate key, value
                if parent[3] % 2 == 0 and key is not None and key != "<<":
                    if key in parent[4]:
                        line = ev.start_mark.line + 1 if ev.start_mark else "?"
                        raise MissionError(
                            f"{source}: line {line}: key {_short(key, 40)} appears twice in "
                            "one mapping (YAML would keep the last)"
                        )
                    parent[4].add(key)
                parent[3] += 1
        if n > MAX_NODES or total > MAX_NODES or (open_ and open_[-1][1] > MAX_NODES):
            raise MissionError(f"{source}: aliases expand to more than {MAX_NODES} values")


def _decode(raw: bytes, source: str) -> str:
    """UTF-8 text (a BOM is allowed); anything else is refused with where it stops being so."""
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        raise MissionError(
            f"{source}: not UTF-8 text (byte 0x{raw[err.start]:02x} at offset {err.start})"
        ) from None


class _Loader(yaml.SafeLoader):
    """YAML 1.1 reads `1e-3` and `2.5e9` as strings (it wants a dot and a sign in the
    exponent): here they are numbers, as YAML 1.2 and every reader of the file take them,
    so a string left in a number's place is one the user quoted."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(text: str) -> object:
    """YAML as missions (and `vpm tune --grid` values) read it."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission YAML file."""
    if not str(path).strip():  # Path("") is the current folder
        raise MissionError("mission: no file named (an empty path)")
    try:
        p = resolve_path(path)
    except (OSError, ValueError) as err:  # a name too long, a NUL byte
        why = getattr(err, "strerror", None) or type(err).__name__
        raise MissionError(f"mission {_short(str(path), 60)}: cannot read ({why})") from None
    source = f"mission {_short(str(p), 120).strip(chr(39))}"
    if p.exists() and not p.is_file() and not p.is_dir():  # a pipe would block the read
        raise MissionError(f"{source}: not a regular file")
    try:
        with open(p, "rb") as f:
            raw = f.read(MAX_BYTES + 1)
    except OSError as err:
        raise MissionError(f"{source}: cannot read ({err.strerror or err})") from None
    if len(raw) > MAX_BYTES:
        raise MissionError(f"{source}: larger than {MAX_BYTES // 1024} KiB: not a mission file")
    text = _decode(raw, source)
    try:
        _check_yaml_shape(text, source)
        data = load_yaml(text)
    except MissionError:
        raise
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise MissionError(f"{source}:{where} is not valid YAML") from None
    except (ValueError, TypeError, OverflowError, RecursionError) as err:
        # e.g. a date that does not exist (2021-13-45): YAML parsed it, Python cannot build it
        raise MissionError(f"{source}: a value cannot be read ({_short(str(err))})") from None
    return parse_mission(data, source)


#: A SITL flight's truth steps (horizon / sitl.truth_dt) beyond this are refused: the
#: default is 154; 20000 take minutes of simulated world per flight.
MAX_TRUTH_STEPS = 20_000


def _inconsistent(m: Mission) -> list[str]:
    """Values each in range that contradict another section (each was flown silently)."""
    g, sim, out = m.glider, m.simulation, []
    if g.elevator_max - g.elevator_min < 1e-3:
        out.append("glider.elevator_min and elevator_max leave the elevator no travel")
    phi0 = sim.initial_state[PHI]
    if not g.elevator_min <= phi0 <= g.elevator_max:
        out.append(
            f"simulation.initial_state φ = {phi0:g} rad is outside the elevator's range "
            f"[{g.elevator_min:g}, {g.elevator_max:g}]"
        )
    relay = m.hardware.relay
    cal = relay.calibration()
    for name, phi in (("elevator_min", g.elevator_min), ("elevator_max", g.elevator_max)):
        us = cal.unclamped(phi)
        if not relay.min_us - 0.5 <= us <= relay.max_us + 0.5:  # the relay would clamp it
            out.append(
                f"glider.{name} {phi:g} rad needs {us:.0f} µs, outside hardware.relay's "
                f"[min_us, max_us] = [{relay.min_us}, {relay.max_us}]: the servo would stop "
                "short while the controller counts on the full travel"
            )
    end = max(sim.steps, m.planner.horizon_steps) * sim.dt
    for t, rate in sim.elevator_rate_schedule:
        if abs(rate) > g.elevator_rate_max:
            out.append(
                f"simulation.elevator_rate_schedule rate {rate:g} rad/s is beyond the servo's "
                f"glider.elevator_rate_max {g.elevator_rate_max:g}"
            )
        if t >= end:
            out.append(
                f"simulation.elevator_rate_schedule time {t:g} s is after the flight ends "
                f"({end:g} s): it would never act"
            )
    n = m.planner.horizon_steps
    if m.planner.noise_smoothing_steps > n:
        out.append(
            f"planner.noise_smoothing_steps {m.planner.noise_smoothing_steps} is longer than "
            f"the horizon ({n} steps)"
        )
    if m.controller.min_replan_steps >= n:
        out.append(
            f"controller.min_replan_steps {m.controller.min_replan_steps} is not shorter than "
            f"the horizon ({n} steps): no replan would ever run"
        )
    d = m.disturbance
    if d is not None and d.inject_time >= end:
        out.append(
            f"disturbance.inject_time {d.inject_time:g} s is after the flight ends "
            f"({end:g} s): the ring would never be fired"
        )
    if d is not None and d.core_radius > d.separation / 4:
        out.append(
            f"disturbance.core_radius {d.core_radius:g} m is more than a quarter of the "
            f"separation {d.separation:g} m (a thin core, a <= R/2: beyond it Kelvin's ring "
            f"speed gives a Γ that grows without bound and flips sign, and the pair's cores "
            f"overlap)"
        )
    return out


def physical_problems(m: Mission) -> list[str]:
    """Why this in-range mission cannot be flown or simulated stably, if it cannot.

    Each value can be inside its declared range while the combination makes the explicit
    integration blow up (the elevator command becomes NaN mid-flight). Measured on the
    default glider at Δt = 10 ms: the state diverges once the plate's added mass exceeds
    about half the glider's mass or inertia (mass 0.01 kg, inertia 3e-5 kg m², chord 0.5 m
    diverged; 0.03 kg, 1e-4 kg m² did not). So, with U the launch speed:
    - the 2D strip model needs span = wing_area / chord >= chord;
    - mass >= 2 m_a, m_a = ρ π c² s / 4 (a flat plate's added mass);
    - inertia >= 2 I_a, I_a = m_a d² + ρ π s (c/2)⁴ / 8, d from the CG to mid-chord;
    - dt <= τ/2, τ = m / (ρ S_w U) (the time in which lift damps a vertical speed);
    - dt · ω <= 1, ω² = ρ S_e U² l / I (the elevator's pitch stiffness);
    - the SITL truth takes at most MAX_TRUTH_STEPS steps over the horizon.
    """
    g, sim = m.glider, m.simulation
    out = []
    c, area, rho = g.chord, g.wing_area, g.air_density
    span = area / c
    if span < c:
        out.append(
            f"glider.chord {c:g} m is longer than the span wing_area/chord = {span:.3g} m "
            f"(aspect ratio {span / c:.2g} < 1): not a wing the 2D model describes"
        )
    m_a = rho * math.pi * c * c * span / 4
    if g.mass < 2 * m_a:
        out.append(
            f"glider.mass {g.mass:g} kg is less than twice the wing's added mass "
            f"{m_a:.3g} kg (ρ π c² s / 4): the explicit integration diverges"
        )
    d = abs(0.5 - m.model.ref_chord_fraction) * c + abs(g.wing_arm)
    i_a = m_a * d * d + rho * math.pi * span * (c / 2) ** 4 / 8
    if g.inertia < 2 * i_a:
        out.append(
            f"glider.inertia {g.inertia:g} kg m² is less than twice the wing's added "
            f"inertia {i_a:.3g} kg m²: the explicit integration diverges"
        )
    speed = max(math.hypot(sim.initial_state[XDOT], sim.initial_state[ZDOT]), 1.0)
    dt = sim.dt
    if rho > 0:  # the model's step, and the truth's, which must be as stable
        tau = g.mass / (rho * area * speed)
        omega = math.sqrt(rho * g.elevator_area * speed**2 * g.tail_arm / g.inertia)
        for key, step in (("simulation.dt", dt), ("sitl.truth_dt", m.sitl.truth_dt)):
            if step > tau / 2:
                out.append(
                    f"{key} {step:g} s is longer than {tau / 2:.3g} s, half the lift's "
                    f"damping time m/(ρ S_w U) at the launch speed {speed:.3g} m/s"
                )
            if step * omega > 1:
                out.append(
                    f"{key} {step:g} s times the pitch frequency {omega:.3g} rad/s "
                    f"(ρ S_e U² l / I) is {step * omega:.2g} > 1: the pitch integration diverges"
                )
    out += _inconsistent(m)
    truth_steps = m.planner.horizon_steps * dt / m.sitl.truth_dt
    if truth_steps > MAX_TRUTH_STEPS:
        out.append(
            f"sitl.truth_dt {m.sitl.truth_dt:g} s makes {truth_steps:.3g} truth steps over "
            f"the {m.planner.horizon_steps * dt:g} s horizon (at most {MAX_TRUTH_STEPS}: "
            f"use >= {m.planner.horizon_steps * dt / MAX_TRUTH_STEPS:.2g} s)"
        )
    return out
