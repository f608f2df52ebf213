"""`vpm fly` in software in the loop, and its failures as a user meets them."""

import contextlib
import json
import math
import os
import re
import subprocess
import sys
import textwrap
import tty
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import serial
from rerun.chunk import RrdReader
from typer.testing import CliRunner

from cli import app
from vpm_taichi import flight, perching, scenarios
from vpm_taichi.controller import PlannerError, PlannerProcess
from vpm_taichi.missions import load_mission, parse_mission
from vpm_taichi.protocol import CHANNELS, FrameDecoder

SMALL = {
    "planner": {"samples": 64, "offline_iterations": 10},
    "policy": {"samples": 32},
    "controller": {"replan_samples": 32, "replan_fit_samples": 32, "replan_iterations": 1},
}

pytestmark = pytest.mark.f32  # the flights as `vpm fly` flies them


def _mission(base="perch_disturbed.yaml", **extra):
    data = load_mission(base).model_dump()
    for section, values in {**SMALL, **extra}.items():
        if isinstance(values, dict):
            data[section].update(values)
        else:
            data[section] = values
    return parse_mission(data)


def test_fast_sitl_is_deterministic_and_replans_on_time():
    m = _mission()
    sim = scenarios.simulator_for(m)
    plan = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    a = flight.fly(m, condition="compensated", seed=3, fast=True, plan=plan, record_wake=False)
    b = flight.fly(m, condition="compensated", seed=3, fast=True, plan=plan, record_wake=False)
    assert a.aborted is None and a.final_error == b.final_error
    np.testing.assert_array_equal(np.array(a.truth), np.array(b.truth))
    stats = a.replan_stats()
    assert stats["answered"] >= 5 and stats["late"] == 0
    assert a.trigger_t is not None and a.ring_fired_t < a.trigger_t < a.ring_fired_t + 0.2
    # The controller's estimate follows the simulated truth (mocap noise, latency, servo).
    # From the 10th frame (the launch has no motion history) to before the t_end row.
    est, truth = np.array(a.estimate)[10:-1], np.array(a.truth)[10:-1]
    # The constant-acceleration filter lags where the acceleration jumps: the ring's jet
    # takes z̈ from −40 to +150 m/s² within a frame (1.1 cm, 0.03 rad measured), the
    # pull-up's start θ̈ (0.02 rad).
    assert np.abs(est[:, :2] - truth[:, :2]).max() < 0.02  # [m]
    assert np.abs(est[:, 2] - truth[:, 2]).max() < 0.05  # [rad]
    assert np.median(np.abs(est[:, 4] - truth[:, 4])) < 0.1
    # The simulated relay reports as the firmware does, every 100 ms: frames taken, none
    # bad, never in failsafe during the flight (the launcher's reports are dropped).
    reports = np.array(a.relay, float)
    assert len(reports) == pytest.approx(a.t[-1] / 0.1, abs=1.5)
    assert (np.diff(reports[:, 1]) > 0).all() and (reports[:, 2:] == 0).all()
    # What a campaign's worker ships back per flight: no copy of the pre-launch plan (its
    # MPPI history made each log 6.4 MB, 2.5 GB in the driver for 400 trials)
    import pickle

    assert len(pickle.dumps(a)) < 1e6


def test_vpm_fly_runs_the_conditions_and_writes_logs_figures_json(tmp_path):
    mission = tmp_path / "m.yaml"
    mission.write_text(
        (tmp_path / "x").parent.joinpath("m.yaml").name
        and textwrap.dedent(
            """
            planner: {samples: 64, offline_iterations: 10}
            policy: {samples: 32}
            controller: {replan_samples: 32, replan_fit_samples: 32, replan_iterations: 1}
            disturbance: {}
            """
        )
    )
    out, js = tmp_path / "fly", tmp_path / "fly.json"
    res = CliRunner().invoke(
        app,
        [
            "fly",
            "-m",
            str(mission),
            "--fast",
            "--condition",
            "all",
            "--out",
            str(out),
            "--json",
            str(js),
        ],
    )
    assert res.exit_code == 0, res.stderr
    summary = json.loads(js.read_text())
    conditions = {"undisturbed", "uncompensated", "compensated", "oracle"}
    assert set(summary["conditions"]) == conditions
    assert summary["conditions"]["undisturbed"]["trigger_s"] == [None]
    assert summary["conditions"]["compensated"]["trigger_s"][0] < 0  # heard on the launcher
    paired = summary["paired_vs_uncompensated"]
    assert set(paired) == {"compensated", "oracle"} and paired["compensated"]["seeds"] == 1
    assert "paired vs uncompensated" in res.stdout
    assert len(summary["figures"]) == 3
    entities = {c.entity_path for c in RrdReader(out / "compensated-00.rrd").stream()}
    for e in (
        "/world/glider/wing",
        "/world/model_wake",
        "/plots/pressure/pa",
        "/plots/state/x/estimate",
        "/plots/state/x/reference",
        "/plots/elevator/command_deg",
    ):
        assert e in entities, e
    assert any(e.startswith("/world/replans/") for e in entities)
    # `step` is the control tick: the frames' series have it, the sensor's own clock not
    # (the 100 pre-launch readings put its step 5 at t = -0.95 s beside tick 5 at 0.04 s)
    columns = {
        c.entity_path: set(c.to_record_batch().schema.names)
        for c in RrdReader(out / "compensated-00.rrd").stream()
        if "time" in c.to_record_batch().schema.names
    }
    assert "step" in columns["/plots/state/x/estimate"]
    assert "step" not in columns["/plots/pressure/pa"]


def _hardware_mission(tmp_path, port, mocap_host="127.0.0.1:9"):
    p = tmp_path / "hw.yaml"
    p.write_text(
        textwrap.dedent(f"""
        backend: hardware
        hardware:
          relay: {{port: "{port}", ready_timeout_s: 0.5}}
          mocap: {{system: vicon, host: "{mocap_host}", connect_timeout_s: 0.5}}
        planner: {{samples: 16, offline_iterations: 1}}
        policy: {{samples: 16}}
        """)
    )
    return p


def test_missing_serial_port_is_one_line_and_exit_1_before_planning(tmp_path):
    mission = _hardware_mission(tmp_path, "/dev/ttyNOPE")
    res = CliRunner().invoke(app, ["fly", "-m", str(mission), "--out", str(tmp_path / "o")])
    assert res.exit_code == 1
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("error: cannot start the flight: serial port /dev/ttyNOPE: cannot open")
    assert "planning" not in res.stderr and "Traceback" not in res.stderr
    assert "nan" not in res.stdout  # no results table of a flight that never was
    assert not (tmp_path / "o").exists()


def test_a_refusal_before_launch_leaves_no_hardware_open(tmp_path, monkeypatch):
    """The planner's memory refusal comes before the hardware is touched (the missing port
    is not what is named); a refusal after it connected (a diverging pre-launch plan) puts
    the relay to neutral and closes the mocap, or the SDK's thread aborted the exit (134)."""
    mission = _hardware_mission(tmp_path, "/dev/ttyNOPE")
    big = "samples: 65536, horizon_steps: 2000, offline_iterations: 1000"  # ~1 TB
    mission.write_text(mission.read_text().replace("samples: 16, offline_iterations: 1", big))
    res = CliRunner().invoke(app, ["fly", "-m", str(mission), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "GiB" in res.stderr and "ttyNOPE" not in res.stderr

    closed = []

    class Part:  # the relay and the mocap client, as connect_hardware returns them
        def __init__(self, name):
            self.name = name

        def close(self):
            closed.append(self.name)
            return True

    def diverging(m, planner):
        p = real(m, planner)
        p.x_nominal[-1] = np.nan
        return p

    real = flight.offline_plan
    monkeypatch.setattr(flight, "connect_hardware", lambda m: (Part("relay"), Part("mocap")))
    monkeypatch.setattr(flight, "offline_plan", diverging)
    mission = _hardware_mission(tmp_path, "/dev/ttyNOPE")
    res = CliRunner().invoke(app, ["fly", "-m", str(mission), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "pre-launch plan is not finite" in res.stderr
    assert closed == ["relay", "mocap"] and "Traceback" not in res.stderr


def test_lock_step_flights_are_refused_on_hardware(tmp_path):
    """--fast replans inside the control loop: on a real glider the relay would go to
    failsafe while a replan ran."""
    mission = _hardware_mission(tmp_path, "/dev/ttyNOPE")
    res = CliRunner().invoke(app, ["fly", "-m", str(mission), "--fast"])
    assert res.exit_code == 2
    assert res.stderr.strip() == "error: --fast (lock-step) flights are for backend: sim"


def test_unreachable_mocap_times_out_with_one_line(tmp_path):
    """A relay on a pty answers; the mocap server (a silent loopback socket) never streams."""
    script = textwrap.dedent(f"""
        import os, select, socket, subprocess, sys, threading, time
        master, slave = os.openpty(); path = os.ttyname(slave)  # slave stays open: no EIO
        import tty; tty.setraw(slave)  # no echo before the CLI opens the port
        def relay():  # READY until the first frame: the port opens after the CLI has planned
            heard = False
            while True:
                if not heard:
                    os.write(master, b"READY vpm-relay 2\\r\\n")
                r, _, _ = select.select([master], [], [], 0.1)
                if r:
                    try:
                        heard = heard or len(os.read(master, 4096)) > 0
                    except OSError:
                        return
        threading.Thread(target=relay, daemon=True).start()
        srv = socket.socket(); srv.bind(("127.0.0.1", 0)); srv.listen(1)
        host = f"127.0.0.1:{{srv.getsockname()[1]}}"
        yaml = open({str(tmp_path / "tpl.yaml")!r}).read()
        yaml = yaml.replace("PORT", path).replace("HOST", host)
        open({str(tmp_path / "hw.yaml")!r}, "w").write(yaml)
        p = subprocess.run([sys.executable, "-m", "cli", "fly", "-m", {str(tmp_path / "hw.yaml")!r},
                            "--out", {str(tmp_path / "o")!r}], capture_output=True, text=True,
                           timeout=120, env={{**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}})
        print(p.returncode); print(p.stderr.strip().splitlines()[-1])
        """)
    _hardware_mission(tmp_path, "PORT", "HOST").rename(tmp_path / "tpl.yaml")
    out = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=180,
        cwd=str(flight.__file__).rsplit("/vpm_taichi", 1)[0],
    )
    code, last = out.stdout.strip().splitlines()[-2:]
    assert code == "1", out.stdout + out.stderr
    assert last.startswith("error: cannot start the flight: mocap vicon at 127.0.0.1:")
    assert "no frame" in last
    assert not (tmp_path / "o").exists()  # checked before planning: nothing was flown


def test_bad_mission_for_fly_exits_2(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("controller:\n  rate_hz: 5\n")
    res = CliRunner().invoke(app, ["fly", "-m", str(p)])
    assert res.exit_code == 2 and "controller.rate_hz: must be >= 10" in res.stderr


def test_oracle_condition_injects_the_true_ring_when_fired():
    """Fired in flight: the oracle injects it at the next frame, before the sensor hears it;
    fired before launch (the mission's): at launch, and compensated also knows it then."""
    d = load_mission("perch_disturbed.yaml").disturbance.model_dump()
    d["inject_time"] = 0.05
    m = _mission(disturbance=d)
    sim = scenarios.simulator_for(m)
    plan = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    log = flight.fly(m, condition="oracle", seed=2, fast=True, plan=plan, record_wake=False)
    assert log.aborted is None and log.ring_fired_t > 0
    assert log.ring_fired_t <= log.injected_t < log.ring_fired_t + 1.5 / 120  # the next frame
    assert log.trigger_t > log.injected_t  # the sensor only hears it later
    m = _mission()
    for condition in ("oracle", "compensated"):
        log = flight.fly(m, condition=condition, seed=2, fast=True, plan=plan, record_wake=False)
        assert log.ring_fired_t < log.trigger_t < 0.0 and log.injected_t == 0.0


def test_the_sensor_hears_a_ring_fired_at_launch_at_once():
    """The trigger's baseline is set on the launcher, so a ring fired at launch 0.3 m from the
    sensor is heard within a few readings, not after a warm-up in flight."""
    d = load_mission("perch_disturbed.yaml").disturbance.model_dump()
    a = math.radians(d["direction_deg"])
    e = np.array([math.cos(a), math.sin(a)])
    d.update(inject_time=0.0, center=(np.asarray(d["sensor_position"]) - 0.3 * e).tolist())
    m = _mission(sitl={"operator_jitter_s": 0.0}, disturbance=d)
    sim = scenarios.simulator_for(m)
    plan = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    log = flight.fly(m, condition="uncompensated", seed=0, fast=True, plan=plan, record_wake=False)
    assert log.ring_fired_t == 0.0 and log.trigger_t is not None
    assert log.trigger_t <= 0.05


def test_in_real_time_the_launchers_readings_all_reach_the_trigger():
    """The pty hands the 100 pre-launch readings over asynchronously: read without waiting,
    none had arrived in half the real-time flights, so a ring fired before launch was heard
    only in flight and entered the model 70 ms (0.5 m) behind. As in lock-step: all of them,
    and the trigger fires on the launcher."""
    from vpm_taichi import runtime

    runtime.init("cpu", "f32", 1)  # as `vpm fly`: the planner process plans in f32
    m = _mission()
    sim = scenarios.simulator_for(m)
    plan = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    fast = flight.fly(m, condition="compensated", seed=0, fast=True, plan=plan, record_wake=False)
    assert fast.trigger_t is not None and fast.trigger_t < 0.0  # this seed's ring: on the launcher
    for _ in range(2):  # a race: lost in half the flights on a loaded machine, rarely idle
        log = flight.fly(
            m, condition="compensated", seed=0, fast=False, plan=plan, record_wake=False
        )
        assert sum(t < 0.0 for t, _ in log.pressure) == 100
        assert log.trigger_t == pytest.approx(fast.trigger_t) and log.injected_t == 0.0


FAULT_RUN = """
import os, signal, subprocess, sys, time
fault, mission, out, js = sys.argv[1:5]
p = subprocess.Popen([sys.executable, "-m", "cli", "fly", "-m", mission, "--out", out,
                      "--json", js], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                     start_new_session=True)  # its own process group, as on a terminal
err = []
for line in p.stderr:  # wait for the launch, then strike mid-flight
    err.append(line)
    if line.startswith("launch:"):
        break
time.sleep(0.25)
if fault == "SIGINT":  # Ctrl-C reaches the whole foreground group, planner included
    os.killpg(p.pid, signal.SIGINT)
elif fault == "SIGTERM":
    os.kill(p.pid, signal.SIGTERM)
else:  # the planner process dies (our grandchild: spawned by multiprocessing)
    kids = open(f"/proc/{p.pid}/task/{p.pid}/children").read().split()
    planner = [k for k in kids if b"spawn_main" in open(f"/proc/{k}/cmdline", "rb").read()]
    os.kill(int(planner[0]), signal.SIGKILL)
stdout, rest = p.communicate(timeout=60)
print(p.returncode)
sys.stdout.write("".join(err) + rest)
"""


def _fault_flight(tmp_path, fault: str) -> tuple[list[str], dict, Path]:
    """`vpm fly` in real time (a 1.5 s horizon) struck by `fault` 0.25 s after launch:
    (exit code and output lines, the condition's JSON summary, its Rerun log)."""
    mission = tmp_path / "m.yaml"
    mission.write_text(
        "planner: {samples: 32, offline_iterations: 3, horizon_steps: 150}\n"
        "policy: {samples: 16}\n"
        "controller: {replan_samples: 16, replan_fit_samples: 16, replan_iterations: 1,"
        " safety_box: [-10, 20, -10, 10]}\n"
    )
    out, js = tmp_path / "o", tmp_path / "o.json"
    res = subprocess.run(
        [sys.executable, "-c", FAULT_RUN, fault, str(mission), str(out), str(js)],
        capture_output=True,
        text=True,
        timeout=240,
        cwd=str(flight.__file__).rsplit("/vpm_taichi", 1)[0],
    )
    lines = res.stdout.splitlines()
    assert "Traceback" not in res.stdout and "Aborted" not in res.stdout, res.stdout
    assert js.exists(), res.stdout + res.stderr
    summary = json.loads(js.read_text())["conditions"]["undisturbed"]
    return lines, summary, out / "undisturbed-00.rrd"


def _entity_times(path: Path, entity: str) -> list[float]:
    """The `time` stamps [s] at which `entity` was logged in a Rerun file."""
    times = []
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == entity and "time" in batch.schema.names:
            times += [v / 1e9 for v in batch.column("time").cast("int64").to_pylist()]
    return times


@pytest.mark.parametrize(
    "fault, code, reason",
    [("SIGINT", 130, "interrupted (Ctrl-C)"), ("SIGTERM", 1, "terminated (SIGTERM)")],
)
def test_faults_mid_flight_end_it_with_neutral_a_log_and_one_line(tmp_path, fault, code, reason):
    """Real time, the planner in its own process: each fault ends the flight, the log and
    the summary are written, the last line says why, and nothing prints a traceback."""
    lines, summary, rrd = _fault_flight(tmp_path, fault)
    assert lines[0] == str(code), lines
    assert lines[-1] == f"error: flight aborted: {reason}", lines
    assert summary["aborted"] == [reason]
    assert max(_entity_times(rrd, "/plots/elevator/command_deg")) < 0.6  # ended early
    assert _entity_times(rrd, "/events")  # the viewer says why


def test_a_planner_that_dies_in_the_air_leaves_the_glider_on_its_last_policy(tmp_path):
    """The planner process is killed 0.25 s into a 1.5 s flight. The control loop does not
    need it: the glider is not sent neutral mid-manoeuvre but flies the horizon out on the
    policy it holds; the run still ends with exit 1 and one line saying when and why, and
    the summary and the viewer record it."""
    lines, summary, rrd = _fault_flight(tmp_path, "planner")
    assert lines[0] == "1", lines
    assert re.fullmatch(
        r"error: the planner process died \(exit code -9\) at t = 0\.\d{3} s; "
        r"the flight finished on its last policy",
        lines[-1],
    ), lines
    assert summary["aborted"] == [None]
    t_fault = float(re.search(r"t = (\d\.\d+) s", summary["planner_fault"][0]).group(1))
    assert 0.2 < t_fault < 1.0
    assert max(_entity_times(rrd, "/plots/elevator/command_deg")) > 1.45  # the whole horizon
    assert math.isfinite(summary["final_error_m"][0])
    assert _entity_times(rrd, "/events") == [pytest.approx(t_fault, abs=1e-3)]


def test_a_flight_that_leaves_the_safety_box_ends_where_it_left():
    """Its final error is the glider's distance from the perch where the flight ended, not
    after flying on to the horizon with its last command."""
    m = _mission("perch.yaml", controller={"safety_box": [-1.0, 1.5, -2.0, 2.0]})
    log = flight.fly(m, seed=0, fast=True, record_wake=False)
    assert log.aborted is not None and log.aborted.startswith("left the safety box")
    t_last, x_last = log.t[-1], log.truth[-1]
    assert t_last < 0.3 and abs(x_last[0] - 1.5) < 0.1  # the last frame inside the box
    target = m.planner.target_state
    assert log.final_error == pytest.approx(
        math.hypot(x_last[0] - target[0], x_last[1] - target[1])
    )
    assert log.final_error > 0.8


def test_a_planner_process_that_cannot_start_is_one_line_and_closes_cleanly():
    """Process.start itself fails (here: a setup that cannot be pickled to the child; on a
    machine out of processes, OSError): one PlannerError line, and the flight's cleanup
    (`close`) must not raise on the process that never started."""
    setup = replace(load_mission("perch.yaml").planner_setup(), x0=lambda: None)
    proc = PlannerProcess(setup)
    with pytest.raises(PlannerError, match=r"^the planner process could not start: \w+"):
        proc.start()
    proc.close()


def test_nan_mocap_pose_is_its_own_abort_reason(tmp_path, monkeypatch):
    """The motioncapture mock streams a NaN pose: the flight never arms on it (a NaN ẋ never
    exceeds the launch speed), it aborts naming the pose, and the relay gets neutral. A
    Ctrl-C while the planner closes marks the flight interrupted, but the fault stays its
    reason (it was overwritten: the exit said Ctrl-C)."""
    import signal

    from vpm_taichi.hardware import MocapClient, MocapConfig

    close = PlannerProcess.close

    def close_under_ctrl_c(self):
        signal.raise_signal(signal.SIGINT)
        close(self)

    monkeypatch.setattr(PlannerProcess, "close", close_under_ctrl_c)

    link, master, slave = _pty_relay()
    body = (("rigid_bodies", "glider(nan,0.2,nan,1,0,0,0)"), ("frequency", "120"))
    mocap = MocapClient(MocapConfig(system="mock", extra=body))
    mocap.connect()
    m = _mission("perch.yaml", backend="hardware")
    sim = scenarios.simulator_for(m)
    plan = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    log = flight.fly(m, plan=plan, link=link, mocap=mocap, fast=False)
    assert log.aborted.startswith("mocap pose not finite on the launcher: x = nan m")
    assert log.fatal and log.neutral_sent and not log.t and log.interrupted == "SIGINT"
    dec = FrameDecoder()
    os.set_blocking(master, False)
    frames = dec.feed(os.read(master, 4096))
    assert frames and frames[-1].channels() == [1500] * 8  # neutral on the way out
    os.close(master)
    os.close(slave)


def test_elevator_integrates_over_the_measured_frame_interval():
    """Mocap at 240 Hz with `rate_hz: 120`: each frame's command moves the elevator by the
    servo rate times the measured interval, not times 1/rate_hz (twice the servo's rate)."""
    from vpm_taichi.hardware import RelayLink
    from vpm_taichi.sitl import SimWorld

    m = _mission("perch.yaml")
    sim = scenarios.simulator_for(m)
    plan = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    world = SimWorld(m.world_setup(), np.random.default_rng(0), disturbed=False)
    world.relay.announce()
    link = RelayLink(m.hardware.relay.config(world.relay.path))
    link.open()
    log = flight.FlightLog("undisturbed", 0, "sim", True, sim.dt, np.zeros(7))
    planner = perching.PerchPlanner(sim, m.replan_settings())
    loop = flight._Flight(
        np.asarray(m.simulation.initial_state), None, m.controller.config(), sim, planner,
        plan, log, world, None, link, None, True, "undisturbed", False,
    )  # fmt: skip
    x_hat = plan.x_nominal[0] + np.array([0, 0, 1.0, 0, 0, 0, 5.0])  # far off: u saturates
    for k in range(8):
        loop.command(k / 240, x_hat)
    steps = np.abs(np.diff(log.phi_cmd))
    rate = m.glider.elevator_rate_max
    assert (steps <= rate / 240 * (1 + 1e-9)).all()  # never faster than the servo
    assert steps[:4] == pytest.approx(np.full(4, rate / 240), rel=1e-9)  # saturated: at it
    link.close()
    world.close()


def test_characterization_recovers_the_rings_speed_circulation_and_trigger_offset():
    """Paper §V-A in SITL: two sensors 2 m apart give the speed, the trigger sensor's peak
    gives Γ, and the offset at the trigger is where the pair's axial flow first exceeds the
    threshold, u(s) = Γh/(π√(a⁴ + (s² + h²)²)) with ½ρu² = 15 Pa, at most one reading later."""
    from vpm_taichi.model import ring_pair
    from vpm_taichi.sitl import characterize_ring

    data = load_mission("perch_disturbed.yaml").model_dump()
    data["disturbance"].update(ring_model="kelvin_ring", core_radius=0.021, speed=6.0)
    m = parse_mission(data)
    ring = m.disturbance.ring()
    gamma = ring_pair(ring.model, ring.cut, ring.speed, ring.separation, ring.core_radius)[0]
    ch = characterize_ring(m.world_setup(), 15.0, 1.0, shots=3)
    assert ch["shots"] == 3
    assert ch["speed"] == pytest.approx(6.0, rel=0.02)
    assert ch["circulation"] == pytest.approx(gamma, rel=0.03)
    h, a, rho = ring.separation / 2, ring.core_radius, m.glider.air_density
    u_t = math.sqrt(2 * 15.0 / rho)
    s_star = math.sqrt(math.sqrt((gamma * h / (math.pi * u_t)) ** 2 - a**4) - h**2)
    e = np.array([math.cos(ring.direction), math.sin(ring.direction)])
    off = np.asarray(ch["offset_from_sensor"])
    ahead = -off @ e  # the pair's centre is still short of the sensor, along its travel
    assert s_star - 6.0 * 0.01 - 0.01 <= ahead <= s_star + 1e-3
    assert abs(off @ np.array([-e[1], e[0]])) < 1e-3  # and on the sensor's line
    assert ch["dropped"] == 0


def test_a_characterization_spoilt_by_pressure_noise_says_so():
    """8 Pa of sensor noise crosses the 15 Pa trigger on the launcher, before the ring: the
    message names the noise and the threshold, not the sensor's position."""
    from vpm_taichi.sitl import characterize_ring

    m = parse_mission(
        {**load_mission("perch_disturbed.yaml").model_dump(), "sitl": {"pressure_noise_pa": 8}}
    )
    with pytest.raises(ValueError, match="fired on the pressure noise before the ring"):
        characterize_ring(m.world_setup(), 15.0, 1.0, shots=2)


def test_a_ring_too_slow_to_characterize_is_refused_at_once(tmp_path):
    """At 1 mm/s a shot would simulate 800 s: it ran minutes with no output."""
    mission = tmp_path / "slow.yaml"
    mission.write_text("disturbance: {speed: 0.001}\n")
    res = CliRunner().invoke(app, ["fly", "-m", str(mission), "--characterize", "--fast"])
    assert res.exit_code == 2, res.output
    assert "the ring would take" in res.stderr.strip().splitlines()[-1]


def test_ring_bound_needs_a_disturbance():
    res = CliRunner().invoke(app, ["plan", "-m", "perch.yaml", "--ring-bound"])
    assert res.exit_code == 2
    assert "disturbance" in res.output and "Traceback" not in res.output


def test_knowing_the_ring_perches_in_the_ideal_world():
    """The disturbed perch's regression (deterministic: `sitl: {ideal: true}`, the shipped
    planner, f32 as `vpm fly` flies): hearing the ring on the launcher, the compensated
    controller ends under 20 cm; blind to it, the same controller ends over 40 cm off
    (measured 8.8 and 53.0 cm: the head-on ring hits the blind glider hard; 58.4 and 58.7
    with the mean velocity in θ too, the step reverted for it: README, the Δt ladder)."""
    from vpm_taichi import runtime

    runtime.init("cpu", "f32")
    data = load_mission("perch_disturbed.yaml").model_dump()
    data["sitl"] = {"ideal": True}
    for k in ("link_latency_s", "mocap_latency_s"):  # the controller's follow the world's
        data["controller"].pop(k)
    m = parse_mission(data)
    sim = scenarios.simulator_for(m)
    plan = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    err = {
        c: flight.fly(m, condition=c, seed=0, fast=True, plan=plan, record_wake=False).final_error
        for c in ("compensated", "uncompensated")
    }
    assert err["compensated"] < 0.20 < 0.40 < err["uncompensated"], err


def test_the_truths_open_loop_flight_lasts_the_plan_whatever_its_step():
    """`fly_open_loop` (the ring bound's truth flights) holds each rate for its share of the
    plan's time: with truth_dt 3 ms (not a divisor of 10 ms) it flies the same 0.77 s as
    at 2.5 ms, so the two end close together (it flew 0.69 s before, 0.5 m short)."""
    from vpm_taichi.sitl import fly_open_loop

    m = load_mission("perch.yaml")
    u = scenarios.elevator_rates(m.simulation.elevator_rate_schedule, 77, 0.01)
    ends = {}
    for truth_dt in (0.0025, 0.003):
        fine = parse_mission({"sitl": {"truth_dt": truth_dt}})
        ends[truth_dt] = fly_open_loop(fine.world_setup(), u, 0.01, None)
    assert np.hypot(*(ends[0.003][:2] - ends[0.0025][:2])) < 0.05, ends


class ScriptedMocap:
    """A `motioncapture` backend (waitForNextFrame, rigidBodies) at 120 Hz: the glider sits
    on the launcher until `launch(wait)`, then flies the (x, z, θ) rows of `path` (one per
    dt); `fail_after` frames in, the stream dies as a reset socket does."""

    def __init__(self, path, dt, fail_after=None):
        self.path, self.dt, self.fail_after = path, dt, fail_after
        self.t_launch = math.inf
        self.frames = 0
        self.rigidBodies = {}

    def launch(self, wait=0.2):
        import time

        self.t_launch = time.monotonic() + wait

    def waitForNextFrame(self):
        import time
        from types import SimpleNamespace

        time.sleep(1 / 120)
        self.frames += 1
        if self.fail_after is not None and self.frames > self.fail_after:
            raise RuntimeError("Connection reset by peer")
        s = (time.monotonic() - self.t_launch) / self.dt
        i = min(max(s, 0.0), len(self.path) - 1.001)
        a, w = int(i), i - int(i)
        x, z, th = (1 - w) * self.path[a, :3] + w * self.path[a + 1, :3]
        rot = SimpleNamespace(w=math.cos(-th / 2), x=0.0, y=math.sin(-th / 2), z=0.0)
        self.rigidBodies = {"glider": SimpleNamespace(position=(x, 0.0, z), rotation=rot)}


def _pty_relay():
    """A relay on a pty: READY, then it takes whatever the PC sends."""
    from vpm_taichi.hardware import RelayConfig, RelayLink

    master, slave = os.openpty()
    tty.setraw(slave)
    port = serial.Serial(os.ttyname(slave), timeout=0.05)  # opening flushes: READY after
    os.write(master, b"READY vpm-relay 2\r\n")
    link = RelayLink(RelayConfig(port=os.ttyname(slave), ready_timeout_s=2.0), port=port)
    link.open()
    return link, master, slave


def test_hardware_flight_estimates_the_glider_it_tracks(tmp_path):
    """Real time on hardware (a pty relay, a scripted mocap stream flying the plan's path):
    after arming on the launcher's clock, the estimate follows the poses the whole flight
    (it froze at the launch state when the launcher's stamps were kept), and the reported
    final error is the last pose's."""
    from vpm_taichi import runtime
    from vpm_taichi.hardware import MocapClient, MocapConfig

    runtime.init("cpu", "f32", 1)  # as `vpm fly`: the planner process plans in f32
    m = _mission("perch.yaml", backend="hardware")
    sim = scenarios.simulator_for(m)
    plan = flight.offline_plan(m, perching.PerchPlanner(sim, m.perch_settings()))
    import threading
    import time

    from vpm_taichi.protocol import encode_status

    link, master, slave = _pty_relay()
    mocap = MocapClient(MocapConfig(system="mock"))
    stream = ScriptedMocap(plan.x_nominal, sim.dt)
    mocap.attach(stream, timeout=1.0)
    done = threading.Event()

    def relay_reports():  # as the firmware: STATUS every 100 ms, failsafe on until commanded
        os.set_blocking(master, False)
        decoder, commanded = FrameDecoder(), False
        while not done.wait(0.1):
            with contextlib.suppress(BlockingIOError):
                got = decoder.feed(os.read(master, 4096))
                commanded = commanded or any(f.kind == CHANNELS for f in got)
            os.write(master, encode_status(7, 2, not commanded, 0))

    threading.Thread(target=relay_reports, daemon=True).start()
    try:
        log = flight.fly(
            m, plan=plan, link=link, mocap=mocap, fast=False, on_armed=lambda _: stream.launch()
        )
    finally:
        done.set()
        time.sleep(0.15)
        os.close(master)
        os.close(slave)
    flown = [r for r in log.relay if r[0] >= 0.0]  # the relay's reports, on the flight's clock
    assert len(flown) >= 5 and all(r[1:3] == (7, 2) and r[0] <= 0.8 for r in flown)
    # The launcher's reports (failsafe on: nothing commanded yet) are not the flight's; the
    # flight's first may still say failsafe, sent before the relay read the first command.
    assert log.relay_failsafe_reports() <= 1
    from vpm_taichi import recording

    rec = recording.open_recording(tmp_path / "f.rrd")
    recording.log_flight(rec, log, sim.glider_params, sim.layout)
    recording.close_recording(rec)
    paths = {c.entity_path for c in RrdReader(tmp_path / "f.rrd").stream()}
    assert {"/plots/relay/failsafe", "/plots/relay/bad_frames"} <= paths
    est, poses = np.array(log.estimate), np.array(log.mocap)
    assert log.aborted is None and len(est) > 60, log.aborted  # ~90 ticks at 120 Hz
    assert abs(est[-1, 0] - poses[-1, 1]) < 0.05 and abs(est[-1, 1] - poses[-1, 2]) < 0.05
    assert est[-1, 0] - est[0, 0] > 2.0  # it flew, in the estimate too
    last = math.hypot(poses[-1, 1] - log.target[0], poses[-1, 2] - log.target[1])
    assert log.final_error == pytest.approx(last, abs=0.05)


def test_a_flight_with_no_frame_still_logs_why_and_what_it_heard(tmp_path):
    """Aborted on its first pose: no per-frame series, but the reason, the poses and the
    pressure readings reach the `.rrd` (before, the file was empty exactly then)."""
    from vpm_taichi import recording

    m = load_mission("perch.yaml")
    sim = scenarios.simulator_for(m)
    log = flight.FlightLog("undisturbed", 0, "hardware", False, sim.dt, np.zeros(7))
    log.mocap.append((0.004, 0.0, float("nan"), 0.0))
    log.pressure += [(-0.02, 1.0), (-0.01, 1.5)]
    log.aborted, log.fatal = "mocap pose not finite at t = 0.004 s", True
    rec = recording.open_recording(tmp_path / "f.rrd")
    recording.log_flight(rec, log, sim.glider_params, sim.layout)
    recording.close_recording(rec)
    paths = {c.entity_path for c in RrdReader(tmp_path / "f.rrd").stream()}
    assert {"/events", "/plots/pressure/pa"} <= paths
    assert _entity_times(tmp_path / "f.rrd", "/events") == [pytest.approx(0.004)]


def test_a_mocap_stream_that_dies_mid_flight_is_named():
    """The backend's wait raises (OptiTrack's boost socket reset): no thread traceback, and
    the flight ends saying the stream was lost, not that the rigid body went missing."""
    from vpm_taichi.hardware import HardwareError, MocapClient, MocapConfig

    mocap = MocapClient(MocapConfig(system="mock"))
    mocap.attach(ScriptedMocap(np.zeros((2, 7)), 0.01, fail_after=3), timeout=1.0)
    with pytest.raises(HardwareError, match=r"stream lost \(Connection reset by peer\)$"):
        for _ in range(10):
            mocap.next_pose(timeout=0.2)


def test_an_interrupt_during_the_cleanup_waits_for_it():
    """A second Ctrl-C while the flight closes (the planner's join takes up to 2 s) used to
    escape `fly` and lose the log; it is held until the block ends, then named."""
    import signal

    done = []
    with flight.signals_deferred() as held:
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGTERM)
        done.append(True)
    assert done == [True] and held == ["SIGINT", "SIGTERM"]
    with pytest.raises(KeyboardInterrupt):  # the handler is back
        signal.raise_signal(signal.SIGINT)


def test_ctrl_c_while_the_planner_process_starts_is_ignored_by_it():
    """A terminal's Ctrl-C reaches the planner child too; while it was still importing, it
    died with a traceback and the start failed."""
    import signal
    import threading
    import time

    proc = PlannerProcess(load_mission("perch.yaml").planner_setup(), 1)

    def strike():
        while getattr(proc, "_proc", None) is None or proc._proc.pid is None:
            time.sleep(0.005)
        time.sleep(0.1)  # inside its imports
        os.kill(proc._proc.pid, signal.SIGINT)

    threading.Thread(target=strike, daemon=True).start()
    proc.start()  # PlannerError if the child died
    proc.close()
    assert proc._proc.exitcode == 0


def test_the_simulated_relay_stops_announcing_once_the_link_answers():
    """READY repeats until the link answers with its CONFIG frame; repeating it until the
    first command filled the pty while the PC was busy, and the pre-launch readings then
    could not be written (BlockingIOError in a campaign trial)."""
    import time

    from vpm_taichi.hardware import ElevatorCalibration, RelayConfig, RelayLink
    from vpm_taichi.sitl import SimRelay

    relay = SimRelay(ElevatorCalibration(), 0.03, 2)
    relay.announce()
    link = RelayLink(RelayConfig(port=relay.path, ready_timeout_s=2.0))
    link.open()
    time.sleep(0.1)
    link.port.reset_input_buffer()  # a READY written as the CONFIG arrived
    time.sleep(0.4)  # 8 more READY lines at the relay's 50 ms period
    assert link.port.in_waiting == 0
    link.close()
    relay.close()
