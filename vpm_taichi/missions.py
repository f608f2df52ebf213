"""Mission files: one typed configuration for glider, model and simulation, loaded from YAML.

Every key is checked: an unknown key, a wrong type or an out-of-range value raises
`MissionError` with a one-line message naming the key and the allowed range. Defaults are
those of DESIGN.md (the MIT "R1" glider, the paper's perch problem).

Hostile files are refused before YAML builds anything: a file over `MAX_BYTES`, one that is
not UTF-8 text, nesting deeper than `MAX_DEPTH`, or aliases that would expand to more than
`MAX_NODES` values (a "billion laughs" file of 1 KB). Every number must be finite and within
±`MAX_MAGNITUDE`; the messages quote at most a few dozen characters of the input.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from .glider import XDOT, ZDOT, GliderParams
from .model import Ring, VPMParams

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
    lev_criterion: Literal["suction", "alpha"] = "suction"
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

    @model_validator(mode="after")
    def _box(self) -> ControllerSection:
        x0, x1, z0, z1 = self.safety_box
        if not (x0 < x1 and z0 < z1):
            raise ValueError(f"safety_box [x_min, x_max, z_min, z_max] is empty: {self.safety_box}")
        return self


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

    @model_validator(mode="before")
    @classmethod
    def _ideal_world(cls, data: object) -> object:
        """Resolve `sitl.ideal` into explicit values, so a dumped mission re-parses the same."""
        if not isinstance(data, dict) or not isinstance(data.get("sitl"), dict):
            return data
        sitl = data["sitl"]
        if sitl.get("ideal") is not True:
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


def _one_line(err: ValidationError) -> str:
    e = err.errors()[0]
    where = _location(e["loc"])
    if e["type"] == "extra_forbidden":
        return f"{where}: unknown key"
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
    """`path` as given, else the shipped mission of that name (`MISSIONS_DIR`)."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    alt = MISSIONS_DIR / p.name
    return alt if alt.exists() else p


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
    """Refuse deep nesting and alias bombs from the YAML event stream, before anything is
    built: the parser is a state machine (no recursion), and the expanded size of each
    anchor is counted, so `*a` costs what it would expand to."""
    size: dict[str, int] = {}
    open_: list[list] = []  # per open collection: [anchor, expanded values so far]
    total = 0
    for ev in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(ev, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            if len(open_) >= MAX_DEPTH:
                line = ev.start_mark.line + 1 if ev.start_mark else "?"
                raise MissionError(f"{source}: line {line}: nested deeper than {MAX_DEPTH}")
            open_.append([ev.anchor, 1])
            continue
        if isinstance(ev, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            anchor, n = open_.pop()
        elif isinstance(ev, yaml.ScalarEvent):
            anchor, n = ev.anchor, 1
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
            open_[-1][1] += n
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


def load_mission(path: str | Path) -> Mission:
    """Read and validate a mission YAML file."""
    try:
        p = resolve_path(path)
    except (OSError, ValueError) as err:  # a name too long, a NUL byte
        why = getattr(err, "strerror", None) or type(err).__name__
        raise MissionError(f"mission {_short(str(path), 60)}: cannot read ({why})") from None
    source = f"mission {_short(str(p), 120).strip(chr(39))}"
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
        data = yaml.safe_load(text)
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
    if rho > 0:
        tau = g.mass / (rho * area * speed)
        if dt > tau / 2:
            out.append(
                f"simulation.dt {dt:g} s is longer than {tau / 2:.3g} s, half the lift's "
                f"damping time m/(ρ S_w U) at the launch speed {speed:.3g} m/s"
            )
        omega = math.sqrt(rho * g.elevator_area * speed**2 * g.tail_arm / g.inertia)
        if dt * omega > 1:
            out.append(
                f"simulation.dt {dt:g} s times the pitch frequency {omega:.3g} rad/s "
                f"(ρ S_e U² l / I) is {dt * omega:.2g} > 1: the pitch integration diverges"
            )
    truth_steps = m.planner.horizon_steps * dt / m.sitl.truth_dt
    if truth_steps > MAX_TRUTH_STEPS:
        out.append(
            f"sitl.truth_dt {m.sitl.truth_dt:g} s makes {truth_steps:.3g} truth steps over "
            f"the {m.planner.horizon_steps * dt:g} s horizon (at most {MAX_TRUTH_STEPS}: "
            f"use >= {m.planner.horizon_steps * dt / MAX_TRUTH_STEPS:.2g} s)"
        )
    return out
