"""Campaigns on Ray (`campaign`): a 2-worker run equals the serial one per seed, a killed
worker's trial is retried, a lost one is reported, and without the extra `--workers` says
how to install it. Small flights (40 steps, few samples) so that the file stays short."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from cli import app
from vpm_taichi import campaign, commands

SMALL = """
planner: {samples: 64, offline_iterations: 10, horizon_steps: 40}
policy: {samples: 32}
controller: {replan_samples: 32, replan_fit_samples: 32, replan_iterations: 1}
disturbance: {}
"""


def _mission(tmp_path) -> str:
    p = tmp_path / "small.yaml"
    p.write_text(SMALL)
    return str(p)


@pytest.fixture(scope="module")
def ray_session():
    """One local Ray (2 CPUs) for the module; the pools join it and leave it running."""
    ray = pytest.importorskip("ray")
    from ray import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # tasks defined here
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        object_store_memory=campaign.OBJECT_STORE_BYTES,
        configure_logging=False,
    )
    yield ray
    ray.shutdown()


def test_two_workers_fly_the_serial_trials_bit_for_bit(tmp_path, ray_session):
    m = _mission(tmp_path)
    kw = {"condition": "all", "trials": 1, "seed": 5, "fast": True}
    serial = commands.fly(m, out=tmp_path / "serial", **kw)
    seen = []
    dist = commands.fly(
        m, out=tmp_path / "dist", workers=2, progress=lambda k, n: seen.append((k, n)), **kw
    )
    assert seen[-1] == (4, 4)  # the paper's three conditions and the oracle
    for c, logs in serial.results.items():
        for a, b in zip(logs, dist.results[c], strict=True):
            assert a.seed == b.seed and a.final_error == b.final_error
            np.testing.assert_array_equal(np.array(a.truth), np.array(b.truth))
            np.testing.assert_array_equal(np.array(a.u), np.array(b.u))
            assert [r.cost for r in a.replans] == [r.cost for r in b.replans]
    # the logs and figures land where the serial run's do
    names = sorted(p.name for p in (tmp_path / "serial").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "dist").iterdir())
    assert "compensated-00.rrd" in names and len(dist.figures) == 3


def test_plan_sweep_of_two_slices_on_two_workers_equals_serial(tmp_path, ray_session):
    m = _mission(tmp_path)
    kw = {
        "iterations": 1,
        "sweep": True,
        "sweep_points": 3,
        "sweep_states": ("xdot", "theta"),
        "sweep_ranges": ((6.0, 8.0), "-0.05,0.05"),
    }
    serial = commands.plan(m, out=tmp_path / "a.npz", log=tmp_path / "a.rrd", **kw)
    dist = commands.plan(m, out=tmp_path / "b.npz", log=tmp_path / "b.rrd", workers=2, **kw)
    assert [s["state"] for s in serial.record["sweeps"]] == ["xdot", "theta"]
    assert serial.record["sweeps"][1]["theta"] == [-0.05, 0.0, 0.05]
    assert serial.record["sweeps"] == dist.record["sweeps"]
    assert serial.record["sweep"] == dist.record["sweeps"][0]


def _die_once(flag: str, item: int) -> tuple[int, int]:
    """Kill the worker process the first time any worker runs it (a flag file says so)."""
    if not os.path.exists(flag):
        open(flag, "w").close()
        os._exit(1)
    return item, os.getpid()


def test_a_killed_workers_trial_is_retried(tmp_path, ray_session):
    flag = str(tmp_path / "died")
    with campaign.RayPool(2, retries=1) as pool:
        got = campaign.ordered(pool, _die_once, flag, [0, 1, 2, 3])
    assert os.path.exists(flag)
    assert [i for i, _ in got] == [0, 1, 2, 3]


def _pid(context: None, item: int) -> tuple[int, int]:
    return item, os.getpid()


def test_more_workers_than_the_cluster_has_cpus_are_not_waited_for(ray_session):
    """4 asked of a 2-CPU cluster: the two actors it cannot schedule would hold their trials
    for ever; the pool takes 2 and flies all the trials."""
    with campaign.RayPool(4) as pool:
        assert pool.workers == 2
        got = campaign.ordered(pool, _pid, None, list(range(6)))
    assert [i for i, _ in got] == list(range(6)) and len({p for _, p in got}) == 2


def test_a_local_ray_gets_no_more_workers_than_the_machine_has_cpus():
    """A fresh local Ray (a process of its own: the suite's session is already up) asked for
    4096 workers starts one per CPU."""
    pytest.importorskip("ray")
    code = (
        "import os; from vpm_taichi import campaign\n"
        "with campaign.RayPool(4096) as pool: print(pool.workers, os.cpu_count())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    workers, cpus = out.stdout.split()[-2:]
    assert workers == cpus


def _always_die(context: None, item: int) -> int:
    os._exit(1)


def _fail_on_three(context: None, item: int) -> int:
    if item == 3:
        raise ValueError("a bad grid point")
    return item


def test_a_failed_trial_costs_no_other(ray_session):
    """Trial 3 of 8 raises: the other seven still run and reach the caller (a tune or a
    flight series keeps them), then the failure is named."""
    got = []
    with campaign.RayPool(2) as pool, pytest.raises(campaign.CampaignError) as err:
        for _, r in pool.map(_fail_on_three, None, list(range(8)), describe=lambda i: f"t{i}"):
            got.append(r)
    assert sorted(got) == [0, 1, 2, 4, 5, 6, 7]
    assert err.value.message == "t3 failed: ValueError: a bad grid point"


def test_a_trial_that_keeps_killing_its_worker_is_reported(ray_session):
    with campaign.RayPool(1, retries=1) as pool, pytest.raises(campaign.CampaignError) as err:
        campaign.ordered(pool, _always_die, None, [7], describe=lambda i: f"trial {i}")
    assert "trial 7: its worker died 2 times" in err.value.message


def test_without_the_extra_workers_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    m = _mission(tmp_path)
    for args in (
        ["fly", "-m", m, "--fast", "--workers", "2"],
        ["plan", "-m", m, "--sweep", "--workers", "2"],
        ["tune", "-m", m, "--workers", "2"],
    ):
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 2, args
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and 'pip install -e ".[cluster]"' in lines[0], lines


def test_an_unreachable_cluster_is_one_line_before_any_planning(tmp_path):
    """Nobody listens at the address: `ray.init` alone would retry for ever."""
    pytest.importorskip("ray")
    m, out = _mission(tmp_path), tmp_path / "o"
    for args in (
        ["fly", "-m", m, "--fast", "--ray-address", "127.0.0.1:1", "--out", str(out)],
        ["plan", "-m", m, "--sweep", "--ray-address", "127.0.0.1:1", "--out", f"{out}.npz"],
    ):
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 1, args
        assert res.stderr.strip().splitlines()[-1] == (
            "error: cannot reach the Ray cluster at 127.0.0.1:1: Connection refused"
        )
        assert "planning" not in res.stderr and not list(tmp_path.glob("o*"))


def test_a_name_lookup_that_never_answers_is_given_up_on(monkeypatch):
    """The resolver hangs (a dead DNS server; the network is the one thing mocked): the
    probe gives up after its timeout instead of blocking `vpm fly --ray-address` for ever."""
    import socket
    import threading
    import time

    release = threading.Event()
    monkeypatch.setattr(socket, "getaddrinfo", lambda *a, **k: release.wait(60))
    monkeypatch.setattr(campaign, "PROBE_TIMEOUT_S", 0.3)
    t0 = time.perf_counter()
    with pytest.raises(campaign.CampaignError, match="no answer to the name lookup in 0.3 s"):
        campaign._probe_cluster("head.example:10001")
    assert time.perf_counter() - t0 < 2.0
    waiting = [t for t in threading.enumerate() if t is not threading.current_thread()]
    assert all(t.daemon for t in waiting)  # nothing holds the interpreter's exit
    release.set()


def test_sigterm_on_a_campaign_is_one_line_and_exit_1(tmp_path):
    """ray.init replaced the CLI's SIGTERM handler with a bare exit (15, no message): the
    pool puts it back, so a campaign ends as a serial run does."""
    import signal
    import subprocess

    pytest.importorskip("ray")
    m, out = _mission(tmp_path), tmp_path / "o"
    p = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cli",
            "fly",
            "-m",
            m,
            "--fast",
            "--workers",
            "1",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=str(commands.__file__).rsplit("/vpm_taichi", 1)[0],
    )
    for line in p.stderr:  # the pool is open (Ray started) before planning
        if line.startswith("planning the perch"):
            break
    p.send_signal(signal.SIGTERM)
    _, rest = p.communicate(timeout=120)
    assert p.returncode == 1, rest
    # before launch, or (the plan is quick) as the trials fly: either way one line
    assert rest.strip().splitlines()[-1].startswith("error: interrupted (SIGTERM)"), rest
    assert "Traceback" not in rest


def test_real_time_flights_are_never_distributed(tmp_path):
    res = CliRunner().invoke(app, ["fly", "-m", _mission(tmp_path), "--workers", "2"])
    assert res.exit_code == 2
    assert len(res.stderr.strip().splitlines()) == 1 and "--fast" in res.stderr


def test_successive_halving_keeps_the_best_half_and_adds_seeds():
    true = {0: 0.5, 1: 0.1, 2: 0.3, 3: 0.2}  # config -> its error on every seed
    asked = []

    def evaluate(todo):
        asked.append(todo)
        return {(c, s): (true[c] + 0.001 * s, None) for c, s in todo}

    trials = [campaign.TuneTrial(i, {"k": i}) for i in range(4)]
    best = campaign.successive_halving(trials, list(range(8)), evaluate, min_seeds=2)
    assert best.index == 1
    assert [len(t) for t in asked] == [8, 4, 0 + 4]  # 4×2 seeds, 2 × 2 more, 1 × 4 more
    assert [t.rung for t in trials] == [0, 2, 0, 1] and len(best.errors) == 8


def test_a_configuration_that_mostly_records_nothing_ranks_last():
    """Errors [nan, nan, nan, 0.01] (three flights aborted on their first frame) against
    0.05 on every seed: the median of the flown ones alone (0.01) made it the best."""
    errors = {0: [math.nan, math.nan, math.nan, 0.01], 1: [0.05] * 4}

    def evaluate(todo):
        return {
            (c, s): (errors[c][s], None if math.isfinite(errors[c][s]) else "x") for c, s in todo
        }

    trials = [campaign.TuneTrial(i, {"k": i}) for i in range(2)]
    best = campaign.successive_halving(trials, list(range(4)), evaluate, min_seeds=4)
    assert best.index == 1
    assert trials[0].median == math.inf and trials[0].aborted == 3


def test_grid_parsing_and_bad_specs():
    g = campaign.parse_grid(["planner.noise_std=2,3", "policy.final_weights=[[1,2],[3,4]]"])
    assert g == {"planner.noise_std": [2, 3], "policy.final_weights": [[1, 2], [3, 4]]}
    assert len(campaign.configurations(g, None)) == 4
    assert len(campaign.configurations(g, 3)) == 3
    for bad in ("noise_std=2", "planner.noise_std", "planner.noise_std=[2"):
        with pytest.raises(ValueError, match="--grid"):
            campaign.parse_grid([bad])
    with pytest.raises(ValueError, match="given twice"):  # the first list was dropped
        campaign.parse_grid(["planner.noise_std=[2]", "planner.noise_std=[4]"])
    with pytest.raises(ValueError, match="sitl.ideal"):  # it flew the full SITL
        campaign.parse_grid(["sitl.ideal=[true]"])
    with pytest.raises(ValueError, match="name is not a section"):  # a TypeError before
        campaign.with_overrides({"name": "perch"}, {"name.x": 1})


def test_tune_checks_its_output_folder_first(tmp_path):
    """A folder under a file was refused only after every flight; an earlier search's
    results were overwritten."""
    m = _mission(tmp_path)
    (tmp_path / "afile").write_text("")
    res = CliRunner().invoke(app, ["tune", "-m", m, "--out", str(tmp_path / "afile" / "sub")])
    assert res.exit_code == 2 and "afile is a file, not a folder" in res.stderr
    assert "planning" not in res.stdout
    (tmp_path / "t").mkdir()
    (tmp_path / "t" / "best.yaml").write_text("")
    res = CliRunner().invoke(app, ["tune", "-m", m, "--out", str(tmp_path / "t")])
    assert res.exit_code == 2 and "holds an earlier search (best.yaml)" in res.stderr
    res = CliRunner().invoke(app, ["tune", "-m", m, "--seeds", "2", "--min-seeds", "100"])
    assert res.exit_code == 2 and "--min-seeds 100: at most --seeds (2)" in res.stderr
    grid = ["--grid", "planner.noise_std=[2, 3]", "--grid", "planner.temperature=[0.05]"]
    res = CliRunner().invoke(app, ["tune", "-m", m, *grid, "--samples", "3"])
    assert res.exit_code == 2 and "--samples 3: the grid has 2 points" in res.stderr


def test_vpm_tune_writes_the_best_mission_and_the_table(tmp_path):
    out, js = tmp_path / "tune", tmp_path / "tune.json"
    res = CliRunner().invoke(
        app,
        [
            "tune",
            "-m",
            _mission(tmp_path),
            "--grid",
            "planner.noise_std=[3.0, 1.0]",
            "--seeds",
            "2",
            "--min-seeds",
            "1",
            "--holdout",
            "1",
            "--out",
            str(out),
            "--json",
            str(js),
        ],
    )
    assert res.exit_code == 0, res.stderr
    summary = json.loads(js.read_text())
    # noise_std 3.0 is the mission's own: flown once, as configuration 0
    assert len(summary["trials"]) == 2
    if summary["best"] == 0:  # nothing to check on the held-apart seed
        assert summary["at_least_as_good"] is None and "mission as given won" in res.stdout
    else:
        assert summary["at_least_as_good"] is not None
        assert summary["holdout_paired"]["seeds"] == 1
    best = commands.load(str(out / "best.yaml"), {})
    assert best.planner.horizon_steps == 40
    rows = (out / "trials.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("config,rung")


def test_the_held_apart_check_compares_the_best_with_the_mission_seed_by_seed(tmp_path):
    """When the mission itself wins there is nothing to check (it compared its own median
    with itself and always said "at least as good"); otherwise the verdict comes with the
    paired comparison on the held-apart seeds."""
    mission, other = campaign.TuneTrial(0, {}), campaign.TuneTrial(1, {"planner.noise_std": 1})
    mission.holdout = [0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70]
    other.holdout = [0.05, 0.25, 0.20, 0.30, 0.45, 0.50, math.nan]  # the last aborted
    args = ("m.yaml", "undisturbed", [0, 1], list(range(2, 9)))
    report = commands.TuneReport(*args, [mission, other], other, tmp_path, tmp_path, tmp_path)
    assert report.at_least_as_good is True
    k, n, d, lo, hi = report.holdout_paired()
    assert (
        (k, n) == (5, 6) and d == pytest.approx(-0.075) and (lo, hi) == pytest.approx((-0.1, 0.05))
    )
    assert "better on 5 of 6, paired median Δ -7.5 cm [-10.0, +5.0]" in report.summary()
    won = commands.TuneReport(*args, [mission, other], mission, tmp_path, tmp_path, tmp_path)
    assert won.at_least_as_good is None and won.holdout_paired() is None
    assert "the mission as given won the search" in won.summary()


@pytest.mark.parametrize(
    ("sig", "code", "name"), [("SIGINT", 130, "Ctrl-C"), ("SIGTERM", 1, "SIGTERM")]
)
def test_an_interrupted_search_ends_with_one_line_and_writes_nothing(tmp_path, sig, code, name):
    """Ctrl-C while the flights run: the flight caught it and the search went on, counting
    it as an aborted flight, and picked its best from that (exit 0); SIGTERM killed it with
    no message. Now both end the search."""
    import signal
    import subprocess
    import time

    m, out = _mission(tmp_path), tmp_path / "t"
    p = subprocess.Popen(
        [sys.executable, "-m", "cli", "tune", "-m", m, "--grid", "planner.noise_std=[2, 4]",
         "--seeds", "8", "--min-seeds", "8", "--holdout", "0", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        cwd=str(commands.__file__).rsplit("/vpm_taichi", 1)[0], start_new_session=True,
    )  # fmt: skip
    for line in p.stderr:
        if line.startswith("planning"):
            break
    time.sleep(4.0)  # the plans are made, the flights under way
    os.killpg(p.pid, getattr(signal, sig))
    _, rest = p.communicate(timeout=120)
    assert p.returncode == code, rest
    assert rest.strip().splitlines()[-1] == (
        f"error: interrupted ({name}) during the search: nothing written"
    )
    assert "Traceback" not in rest and not (out / "best.yaml").exists()
