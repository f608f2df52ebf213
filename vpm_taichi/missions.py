"""Mission files: one typed configuration for glider, model and simulation, loaded from YAML.

Every key is checked: an unknown key, a wrong type or an out-of-range value raises
`MissionError` with a one-line message naming the key and the allowed range. Defaults are
those of DESIGN.md (the MIT "R1" glider, the paper's perch problem).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .glider import GliderParams
from .model import Ring, VPMParams

MISSIONS_DIR = Path(__file__).resolve().parent.parent / "missions"

Positive = Annotated[float, Field(gt=0)]


class MissionError(ValueError):
    """A mission that cannot be used; str() is the one-line message for the user."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GliderSection(_Strict):
    """Glider constants [SI]; see `GliderParams`."""

    mass: Positive = 0.08
    inertia: Positive = 0.0015
    wing_area: Positive = 0.0885
    elevator_area: Positive = 0.0147
    wing_arm: float = 0.0
    tail_arm: Positive = 0.27
    elevator_arm: Annotated[float, Field(ge=0)] = 0.022
    chord: Annotated[float, Field(gt=0, le=2.0)] = 0.15
    air_density: Positive = 1.204
    gravity: Annotated[float, Field(ge=0)] = 9.81
    elevator_min: Annotated[float, Field(ge=-math.pi / 2, le=0)] = -0.9473
    elevator_max: Annotated[float, Field(ge=0, le=math.pi / 2)] = 0.4463
    elevator_rate_max: Positive = 13.0

    def params(self) -> GliderParams:
        return GliderParams(**self.model_dump())


class ModelSection(_Strict):
    """Vortex particle model settings; see `VPMParams`."""

    wing: Literal["vpm", "flat_plate"] = "vpm"
    bound_vortices: Annotated[int, Field(ge=2, le=200)] = 20
    core_radius_chords: Annotated[float, Field(gt=0, le=0.5)] = 0.02
    shed_offset: Literal["convective", "fixed"] = "convective"
    shed_fraction: Annotated[float, Field(gt=0, le=1)] = 0.25
    shed_floor_chords: Annotated[float, Field(gt=0, le=0.5)] = 0.005
    shed_offset_chords: Annotated[float, Field(gt=0, le=0.5)] = 0.02
    decay_rate: Annotated[float, Field(ge=0, lt=1)] = 0.2
    alpha_crit_deg: Annotated[float, Field(ge=0, le=90)] = 15.0
    max_wake_particles: Annotated[int, Field(ge=2, le=10000)] = 60
    merge_rule: Literal["weighted", "mean"] = "weighted"
    ref_chord_fraction: Annotated[float, Field(ge=0, le=1)] = 0.25
    max_disturbance_pairs: Annotated[int, Field(ge=1, le=16)] = 2

    def params(self) -> VPMParams:
        return VPMParams(
            bound_vortices=self.bound_vortices,
            core_radius_chords=self.core_radius_chords,
            shed_offset=self.shed_offset,
            shed_fraction=self.shed_fraction,
            shed_floor_chords=self.shed_floor_chords,
            shed_offset_chords=self.shed_offset_chords,
            decay_rate=self.decay_rate,
            alpha_crit=math.radians(self.alpha_crit_deg),
            max_wake=self.max_wake_particles,
            merge_rule=self.merge_rule,
            ref_chord_fraction=self.ref_chord_fraction,
            max_disturbance_pairs=self.max_disturbance_pairs,
            wing_model=self.wing,
        )


class SimulationSection(_Strict):
    """Integration and the open-loop flight of `vpm simulate`."""

    dt: Annotated[float, Field(gt=0, le=0.1)] = 0.01
    steps: Annotated[int, Field(ge=1, le=1_000_000)] = 77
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
    """A vortex ring, planarized to a counter-rotating pair (paper §V): speed and separation
    from the offline characterization; where it is and when it is injected (`vpm simulate`,
    `vpm plan`; in `vpm fly` the simulated operator fires it at inject_time ± jitter).
    The pressure sensor sits in its path; on a trigger the controller injects the pair at
    sensor_position + offset_from_sensor (the characterization)."""

    speed: Annotated[float, Field(gt=0, le=50)] = 7.5
    separation: Annotated[float, Field(gt=0, le=5)] = 0.28
    core_radius: Annotated[float, Field(gt=0, le=1)] = 0.03  # a ring's core: ~10% of d
    ring_model: Literal["paper_pair", "kelvin_ring"] = "paper_pair"  # see model.ring_pair
    cut: Literal["fade", "instant"] = "fade"  # cut by the wing: fade over d/U, or the paper's
    center: tuple[float, float] = (2.5, -2.5)
    direction_deg: float = 90.0
    inject_time: Annotated[float, Field(ge=0)] = 0.05
    sensor_position: tuple[float, float] = (2.5, -2.0)
    sensor_facing_deg: float = -90.0  # the sensor's outward normal (here: facing down)
    offset_from_sensor: tuple[float, float] = (0.0, -0.225)  # `vpm fly --characterize`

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

    horizon_steps: Annotated[int, Field(ge=1, le=10000)] = 77
    samples: Annotated[int, Field(ge=2, le=65536)] = 256
    iterations: Annotated[int, Field(ge=1, le=1000)] = 3  # per replan in flight
    offline_iterations: Annotated[int, Field(ge=1, le=10000)] = 40  # `vpm plan`
    temperature: Annotated[float, Field(gt=0)] = 0.05  # λ
    noise_std: Annotated[float, Field(gt=0, le=100)] = 3.0  # σ [rad/s] per step
    noise_smoothing_steps: Annotated[int, Field(ge=1, le=1000)] = 5  # moving-average window
    target_state: State7 = (3.5, 0.0, math.pi / 4, 0.0, 0.5, -0.5, 0.0)  # x_d
    terminal_weights: Weights7 = (10.0, 10.0, 1.0, 0.0, 0.2, 0.2, 0.2)  # diag Q
    seed: int = 0


class PolicySection(_Strict):
    """Least-squares system synthesis and TVLQR (paper §IV-B)."""

    samples: Annotated[int, Field(ge=8, le=65536)] = 256  # K
    state_std: Weights7 = (0.01, 0.01, 0.01, 0.01, 0.1, 0.1, 0.1)  # Σ_x^½
    input_std: Annotated[float, Field(ge=0, le=100)] = 1.0  # Σ_u^½ [rad/s]
    state_weights: Weights7 = (0.1, 0.1, 5.0, 0.1, 0.1, 0.1, 5.0)  # diag Q_c
    final_weights: Weights7 = (400.0, 400.0, 10.0, 1.0, 1.0, 1.0, 1.0)  # diag Q_f,c
    input_weight: Annotated[float, Field(gt=0)] = 0.01  # R_c
    fd_eps: tuple[float, float, float, float, float, float] = (1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-2)


class ControllerSection(_Strict):
    """The NMPC (paper §IV-C) and its estimator and safety limits."""

    rate_hz: Annotated[float, Field(ge=10, le=1000)] = 120.0
    replan_hz: Annotated[float, Field(gt=0, le=100)] = 10.0
    planning_latency_s: Annotated[float, Field(gt=0, le=1)] = 0.1
    replan_iterations: Annotated[int, Field(ge=1, le=100)] = 3
    replan_samples: Annotated[int, Field(ge=2, le=65536)] | None = None  # default: planner's
    replan_fit_samples: Annotated[int, Field(ge=8, le=65536)] | None = None  # default: policy's
    launch_speed: Annotated[float, Field(gt=0, le=30)] = 3.0
    safety_box: tuple[float, float, float, float] = (-1.0, 6.0, -2.0, 2.0)
    stale_mocap_s: Annotated[float, Field(gt=0, le=1)] = 0.05
    estimator_discount: Annotated[float, Field(gt=0, lt=1)] = 0.5  # α-β-γ filter θ
    link_latency_s: Annotated[float, Field(ge=0, le=0.5)] = 0.03
    mocap_latency_s: Annotated[float, Field(ge=0, le=0.5)] = 0.008  # extrapolated by the estimator
    trigger_threshold_pa: Annotated[float, Field(gt=0)] = 15.0
    trigger_baseline_tau_s: Annotated[float, Field(gt=0)] = 1.0


class MocapSection(_Strict):
    system: Literal["vicon", "optitrack", "qualisys", "vrpn", "mock"] = "vicon"
    host: str = "192.168.1.10"
    rigid_body: str = "glider"
    forward_axis: Literal["+x", "-x", "+y", "-y", "+z", "-z"] = "+x"
    up_axis: Literal["+x", "-x", "+y", "-y", "+z", "-z"] = "+z"
    body_forward_axis: Literal["+x", "-x", "+y", "-y", "+z", "-z"] = "+x"
    connect_timeout_s: Annotated[float, Field(gt=0, le=60)] = 3.0


class RelaySection(_Strict):
    port: str = "/dev/ttyUSB0"
    baud: Annotated[int, Field(ge=1200, le=2_000_000)] = 115200
    channels: Annotated[int, Field(ge=1, le=8)] = 8
    elevator_channel: Annotated[int, Field(ge=1, le=8)] = 2
    neutral_us: Annotated[int, Field(ge=1000, le=2000)] = 1500
    us_per_rad: Annotated[float, Field(gt=0)] = 527.8
    reverse: bool = False
    min_us: Annotated[int, Field(ge=500, le=2500)] = 1000
    max_us: Annotated[int, Field(ge=500, le=2500)] = 2000
    ready_timeout_s: Annotated[float, Field(gt=0, le=30)] = 3.0


class HardwareSection(_Strict):
    mocap: MocapSection = MocapSection()
    relay: RelaySection = RelaySection()


class SitlSection(_Strict):
    """The simulated world of `backend: sim`."""

    truth_dt: Annotated[float, Field(gt=0, le=0.1)] = 0.005
    launch_std: Weights7 = (0.02, 0.02, 0.02, 0.0, 0.15, 0.1, 0.1)
    mocap_noise_m: Annotated[float, Field(ge=0)] = 5e-4
    mocap_noise_rad: Annotated[float, Field(ge=0)] = 3e-3
    mocap_latency_s: Annotated[float, Field(ge=0, le=0.5)] = 0.008
    link_latency_s: Annotated[float, Field(ge=0, le=0.5)] = 0.03
    operator_jitter_s: Annotated[float, Field(ge=0, le=1)] = 0.05
    pressure_noise_pa: Annotated[float, Field(ge=0)] = 1.0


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


def _location(loc: tuple) -> str:
    return ".".join(str(p) for p in loc) or "(top level)"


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


def _one_line(err: ValidationError) -> str:
    e = err.errors()[0]
    where = _location(e["loc"])
    if e["type"] == "extra_forbidden":
        return f"{where}: unknown key"
    msg = e["msg"].removeprefix("Value error, ")
    if any(k in e.get("ctx", {}) for k in _BOUNDS):
        msg = "must be " + " and ".join(_allowed_range(e["loc"]))
    return f"{where}: {msg}, got {e.get('input')!r}"


def resolve_path(path: str | Path) -> Path:
    """`path` as given, else the file of that name in the project's missions/ folder."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    alt = MISSIONS_DIR / p.name
    return alt if alt.exists() else p


def parse_mission(data: object, source: str = "mission") -> Mission:
    """Validate already-parsed YAML data."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise MissionError(f"{source}: expected a mapping of sections, got {type(data).__name__}")
    try:
        return Mission.model_validate(data)
    except ValidationError as err:
        raise MissionError(f"{source}: {_one_line(err)}") from None


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission YAML file."""
    p = resolve_path(path)
    try:
        text = p.read_text()
    except OSError as err:
        raise MissionError(f"mission {path}: cannot read ({err.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" line {mark.line + 1}" if mark else ""
        raise MissionError(f"mission {p}:{where} is not valid YAML") from None
    return parse_mission(data, f"mission {p}")
