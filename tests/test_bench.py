"""`vpm bench`'s bookkeeping (its timings are measured by the command, not asserted here)."""

import json

import numpy as np
from typer.testing import CliRunner

from cli import app
from vpm_taichi.bench import pair_evaluations
from vpm_taichi.glider import GliderParams
from vpm_taichi.model import VPMParams
from vpm_taichi.rollout import Simulator


def test_pair_count_follows_the_wake_growth_and_cap():
    sim = Simulator(GliderParams(), VPMParams(bound_vortices=4, max_wake=5), 0.01)
    shed = np.array([[0, 1, 0, 1, 1, 0]])
    nc, nb, expected, nw = 5, 4, 0, 0
    for s in shed[0]:  # by hand: TEV every step, LEV when shed, capped at N_w,max
        post = nw + 1 + s
        expected += nc * nw + nb * post + post * (post + nb)
        nw = min(post, 5)
    assert pair_evaluations(shed, sim, np.zeros(1, np.int32)) == expected


def test_bench_command_writes_rows_the_numpy_baseline_and_cpu_time(tmp_path):
    """One run (each run JIT-compiles without the offline cache, ~9 s): the rows, the NumPy
    baseline at the first batch only, the ceiling row, the mission's pair kernel, and on one
    thread a rollout's CPU time is its wall time (the process clock charges what ran, and
    only that), within the clocks' granularity."""
    out = tmp_path / "bench.json"
    args = ["bench", "--batches", "1,8", "--repeats", "3", "--steps", "40", "--threads", "1"]
    res = CliRunner().invoke(app, [*args, "--json", str(out)])
    assert res.exit_code == 0, res.stderr
    data = json.loads(out.read_text())
    assert [r["batch"] for r in data["rows"]] == [1, 8]
    assert data["rows"][0]["numpy_ms"] > 0 and data["rows"][0]["speedup"] > 0
    assert data["rows"][1]["numpy_ms"] is None
    assert data["pair_ceiling_per_s"] > data["rows"][1]["pairs_per_s"] > 0
    assert data["settings"]["pair_kernel"] == "fast"  # the mission's, f32 on the CPU
    row = data["rows"][1]
    assert 0.5 * row["ms_min"] < row["cpu_ms_min"] < 1.5 * row["ms_median"] + 1.0, row


def test_bench_rejects_bad_batches():
    res = CliRunner().invoke(app, ["bench", "--batches", "1,x"])
    assert res.exit_code == 2 and "--batches" in res.stderr
