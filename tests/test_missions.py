"""Mission files: defaults, the shipped missions, and one-line errors for bad input."""

import math
from dataclasses import asdict, replace

import numpy as np
import pytest

from vpm_taichi.glider import GliderParams
from vpm_taichi.missions import (
    MISSIONS_DIR,
    Mission,
    MissionError,
    ModelSection,
    load_mission,
    parse_mission,
)
from vpm_taichi.model import VPMParams


def test_defaults_are_the_design_values():
    m = Mission()
    assert m.glider.params() == GliderParams()
    assert m.model.params() == VPMParams()
    assert m.simulation.dt == 0.01 and m.simulation.steps == 77
    assert m.simulation.initial_state == (0, 0, 0, 0, 7, 0, 0)
    assert math.isclose(GliderParams().span * GliderParams().chord, 0.0885)


@pytest.mark.parametrize("name", ["perch.yaml", "perch_disturbed.yaml", "perch_hardware.yaml"])
def test_shipped_missions_load(name):
    m = load_mission(MISSIONS_DIR / name)
    assert asdict(m.glider.params()) == asdict(GliderParams())
    if name == "perch_disturbed.yaml":
        assert m.disturbance.speed == 7.5 and m.disturbance.separation == 0.28


def test_mission_is_found_in_the_missions_folder_from_elsewhere(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert load_mission("perch.yaml").name == "perch"


@pytest.mark.parametrize(
    "data, expected",
    [
        ({"model": {"bogus": 1}}, "model.bogus: unknown key"),
        ({"simulation": {"dt": -0.01}}, "simulation.dt:"),
        ({"model": {"bound_vortices": 1}}, "model.bound_vortices:"),
        ({"model": {"merge_rule": "fancy"}}, "model.merge_rule:"),
        ({"model": {"pair_kernel": "quick"}}, "model.pair_kernel:"),
        (
            {"simulation": {"initial_state": [0, 0]}},
            "simulation.initial_state: needs 7 values, got 2",
        ),
        (
            {"simulation": {"initial_state": [0] * 9}},
            "simulation.initial_state: needs 7 values, got 9",
        ),
        ({"policy": {"fd_eps": [0] * 6}}, "policy.fd_eps.0: Input should be greater than 0"),
        ({"planner": {"seed": -1}}, "planner.seed: must be >= 0"),
        ({"controller": {"replan_hz": 1e-9}}, "controller.replan_hz: must be >= 0.1"),
        # pydantic read these as numbers: `mass: yes` flew a 1 kg glider
        ({"glider": {"mass": True}}, "glider.mass: must be a number, got True"),
        ({"planner": {"iterations": True}}, "planner.iterations: must be a number"),
        ({"simulation": {"dt": "0.01"}}, "simulation.dt: must be a number, got the string"),
        ({"simulation": {"initial_state": [0, 0, 0, 0, True, 0, 0]}}, "must be a number"),
        ([1, 2], "expected a mapping"),
    ],
)
def test_bad_values_get_one_line_errors_naming_the_key(data, expected):
    with pytest.raises(MissionError) as err:
        parse_mission(data, "mission x.yaml")
    msg = str(err.value)
    assert expected in msg and "\n" not in msg


def test_an_empty_mission_path_is_named_as_such():
    """Path("") is the current folder: the message read "mission .: cannot read (Is a
    directory)"."""
    with pytest.raises(MissionError, match="no file named"):
        load_mission("")


def test_range_is_named():
    with pytest.raises(MissionError, match=r"simulation\.dt: must be > 0 and <= 0.1, got -0\.01"):
        parse_mission({"simulation": {"dt": -0.01}})


def test_malformed_yaml_names_the_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("model:\n  bound_vortices: 20\n   oops: [\n")
    with pytest.raises(MissionError, match=r"line \d+ is not valid YAML"):
        load_mission(p)


def test_exponents_are_numbers_and_quoted_numbers_are_not(tmp_path):
    """YAML 1.1 reads 1e-3 as a string (pydantic then took it as a number, so a quoted
    "0.01" passed too): an exponent is a number, a quoted number is refused."""
    p = tmp_path / "m.yaml"
    p.write_text("model: {core_radius_chords: 2e-2}\nglider: {gravity: 9.81e0}\n")
    m = load_mission(p)
    assert m.model.core_radius_chords == 0.02 and m.glider.gravity == 9.81
    p.write_text('simulation: {dt: "0.01"}\n')
    with pytest.raises(MissionError, match="simulation.dt: must be a number, got the string"):
        load_mission(p)


def test_a_pipe_is_not_read_as_a_mission(tmp_path):
    """Opening a FIFO for reading blocks until a writer comes: it hung `vpm simulate`."""
    import os

    fifo = tmp_path / "m.yaml"
    os.mkfifo(fifo)
    with pytest.raises(MissionError, match="not a regular file"):
        load_mission(fifo)


def test_missing_file(tmp_path):
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(tmp_path / "nope.yaml")


@pytest.mark.parametrize(
    "data, expected",
    [
        ({"hardware": {"relay": {"channels": 1}}}, "elevator_channel 2 is beyond channels 1"),
        ({"hardware": {"relay": {"min_us": 1600}}}, "neutral_us 1500 must lie in [min_us"),
        ({"controller": {"safety_box": [6, -1, -2, 2]}}, "safety_box [x_min, x_max"),
        (  # z would read -x: the plane's height is the distance flown
            {"hardware": {"mocap": {"forward_axis": "+x", "up_axis": "-x"}}},
            "forward_axis +x and up_axis -x are the same axis",
        ),
        ({"hardware": {"relay": {"max_us": 2200}}}, "hardware.relay.max_us"),  # past PPM's
        # each of these was flown or planned silently:
        ({"glider": {"elevator_min": 0.0, "elevator_max": 0.0}}, "leave the elevator no travel"),
        ({"simulation": {"initial_state": [0, 0, 0, 5, 7, 0, 0]}}, "φ = 5 rad is outside"),
        ({"simulation": {"elevator_rate_schedule": [[0, -1e8]]}}, "beyond the servo's"),
        ({"simulation": {"elevator_rate_schedule": [[100, -4]]}}, "after the flight ends"),
        # the relay would clamp full down to 1000 µs, -0.57 rad, the controller's -0.95
        ({"hardware": {"relay": {"neutral_us": 1300}}}, "glider.elevator_min -0.9473 rad needs"),
        ({"hardware": {"relay": {"us_per_rad": 600}}}, "needs 932 µs, outside hardware.relay"),
        ({"planner": {"noise_smoothing_steps": 1000}}, "longer than the horizon"),
        ({"controller": {"min_replan_steps": 10000}}, "no replan would ever run"),
        ({"disturbance": {"inject_time": 60}}, "the ring would never be fired"),
        ({"sitl": {"mocap_noise_m": 1e9}}, "sitl.mocap_noise_m"),
        (  # Γ = 44 798 m²/s at a = 0.872 m, −96.5 at 1 m (ln(8R/a) − 1/4 → 0 and below)
            {"disturbance": {"core_radius": 0.872}},
            "disturbance.core_radius 0.872 m is more than a quarter of the separation",
        ),
    ],
)
def test_inconsistent_sections_are_refused_naming_the_values(data, expected):
    with pytest.raises(MissionError) as err:
        parse_mission(data, "mission x.yaml")
    assert expected in str(err.value) and "\n" not in str(err.value)


def test_model_section_defaults_are_the_models():
    """The mission's model defaults and the model's own agree (one source of truth), and the
    shipped perch mission spells out those defaults."""
    assert ModelSection().params() == VPMParams()
    assert load_mission("perch.yaml").model.params() == VPMParams()


def test_every_sections_defaults_are_its_dataclasses():
    """Each default is written once, in the dataclass a section builds: an empty mission
    builds exactly the dataclasses' defaults (no copy that could drift)."""
    from vpm_taichi.controller import ControllerConfig
    from vpm_taichi.hardware import ElevatorCalibration, MocapConfig, RelayConfig
    from vpm_taichi.mppi import MPPIConfig
    from vpm_taichi.perching import PerchSettings, PolicySettings
    from vpm_taichi.sitl import WorldConfig

    m = Mission()
    assert m.glider.params() == GliderParams()
    assert m.model.params() == VPMParams()
    assert m.planner.mppi() == MPPIConfig()
    assert m.policy.settings() == PolicySettings()
    assert m.perch_settings() == PerchSettings()
    assert m.replan_settings() == PerchSettings()  # no replan_* overrides by default
    assert m.controller.config() == ControllerConfig()
    assert m.hardware.relay.config() == RelayConfig()
    assert m.hardware.relay.calibration() == ElevatorCalibration()
    assert m.hardware.mocap.config() == MocapConfig()
    assert m.sitl.config() == WorldConfig()


def test_the_simulated_world_is_built_from_settings_not_the_mission():
    """`Mission.world_setup` is the one conversion; `ideal` resolves into the world's values."""
    m = load_mission("perch_disturbed.yaml")
    w = m.world_setup()
    assert w.glider == m.glider.params() and w.vpm == m.model.params()
    assert w.cannon.ring == m.disturbance.ring() and w.cannon.inject_time == -0.15
    # the sensor faces the oncoming ring
    assert math.cos(w.cannon.sensor_facing - w.cannon.ring.direction) == pytest.approx(-1.0)
    ideal = parse_mission({"simulation": {"dt": 0.01}, "sitl": {"ideal": True}}).world_setup()
    assert ideal.config.truth_dt == 0.01 and ideal.config.link_latency_s == 0.0
    assert load_mission("perch.yaml").world_setup().cannon is None


def test_the_truths_wake_is_the_models_unless_the_world_sets_its_own():
    from vpm_taichi.sitl import truth_simulator

    m = load_mission("perch.yaml")
    default = truth_simulator(m.world_setup())
    assert default.dt == m.sitl.truth_dt and default.vpm == m.model.params()
    fine = parse_mission({"sitl": {"truth_dt": 0.0025, "truth_max_wake_particles": 240}})
    sim = truth_simulator(fine.world_setup())
    assert sim.dt == 0.0025 and sim.vpm.max_wake == 240
    assert sim.vpm == replace(fine.model.params(), max_wake=240)  # nothing else moves
    assert sim.initial_state(np.zeros(7)).vortices.shape[2] >= 240 + 2


def test_replans_take_the_controllers_sample_counts_and_the_process_gets_built_settings():
    import pickle

    m = parse_mission({"controller": {"replan_samples": 48, "replan_fit_samples": 32}})
    s = m.replan_settings()
    assert (s.mppi.samples, s.policy.samples) == (48, 32)
    assert m.perch_settings().mppi.samples == 256
    setup = pickle.loads(pickle.dumps(m.planner_setup()))  # what crosses to the process
    assert setup.settings == s and setup.glider == m.glider.params()
    assert setup.min_replan_steps == m.controller.min_replan_steps


def test_a_key_given_twice_is_refused_naming_it_and_its_line(tmp_path):
    p = tmp_path / "twice.yaml"
    p.write_text("glider:\n  mass: 0.5\nmodel: {decay_rate: 0.1}\nglider:\n  mass: 0.9\n")
    with pytest.raises(MissionError, match=r"line 4: key 'glider' appears twice"):
        load_mission(p)
    ok = tmp_path / "ok.yaml"  # the same key in two sections is not a repeat
    ok.write_text("planner: {seed: 3, samples: 16}\npolicy: {samples: 8}\n")
    assert load_mission(ok).policy.samples == 8


@pytest.mark.parametrize("value", [True, 1, "true", "yes", "on"])
def test_ideal_is_resolved_for_every_spelling_of_true(value):
    """pydantic reads 1 and "yes" as true: the ideal world must be resolved for them too, not
    flown as the full SITL under an `ideal` flag."""
    s = parse_mission({"sitl": {"ideal": value}}).sitl
    assert s.ideal and s.truth_dt == 0.01 and s.link_latency_s == 0.0 and s.mocap_noise_m == 0.0


def test_a_truth_step_the_model_would_refuse_is_refused():
    with pytest.raises(MissionError, match=r"sitl\.truth_dt 0\.06 s is longer than"):
        parse_mission({"sitl": {"truth_dt": 0.06}})
