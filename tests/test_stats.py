"""Experiment statistics: the order-statistics interval of a median and paired comparisons."""

import numpy as np
import pytest

from vpm_taichi.stats import (
    ci_coverage,
    median_ci,
    min_samples_for_ci,
    paired_difference_ci,
    paired_wins,
)


@pytest.mark.parametrize("n", [7, 10, 20, 25])
def test_median_ci_covers_the_true_median_at_least_at_its_level(n):
    """For samples of n from a skewed distribution (exponential, median ln 2), the 95%
    interval holds the true median as often as the binomial formula says, and never less
    than 95% (the percentile bootstrap held it 87.5% of the time at n = 7, ~93% at 20)."""
    rng = np.random.default_rng(n)
    reps = 4000
    hits = [lo <= np.log(2) <= hi for _, lo, hi in (median_ci(x) for x in
                                                      rng.exponential(size=(reps, n)))]  # fmt: skip
    sigma = np.sqrt(0.05 * 0.95 / reps)
    assert np.mean(hits) == pytest.approx(ci_coverage(n), abs=4 * sigma)
    assert ci_coverage(n) >= 0.95 and np.mean(hits) > 0.95 - 4 * sigma


def test_median_ci_is_the_order_statistics_interval():
    """n = 20: ranks 6 and 15 (P(Bin(20, ½) ≤ 5) = 2.07%, coverage 95.86%)."""
    x = np.random.default_rng(0).permutation(np.arange(1.0, 21.0))
    assert median_ci(x) == (10.5, 6.0, 15.0)
    assert ci_coverage(20) == pytest.approx(1 - 2 * 21700 / 2**20)


def test_no_interval_from_fewer_samples_than_can_reach_the_level():
    """[min, max] of n samples holds the median with 1 − 2^(1−n): 75% at n = 3, 93.75% at 5,
    96.9% at 6. Below 6 the bootstrap's "95%" interval was [min, max] and held it 75% of the
    time at n = 3; now there is none."""
    assert min_samples_for_ci(0.95) == 6 and min_samples_for_ci(0.9) == 5
    rng = np.random.default_rng(3)
    held = np.mean([min(x) <= 0.0 <= max(x) for x in rng.normal(size=(4000, 3))])
    assert held == pytest.approx(0.75, abs=0.03)  # what the old interval delivered
    m, lo, hi = median_ci([3.0, 1.0, 2.0])
    assert m == 2.0 and np.isnan(lo) and np.isnan(hi)
    assert np.isfinite(median_ci(rng.normal(size=6))[1:]).all()


def test_median_ci_brackets_the_median_and_narrows_with_more_samples():
    rng = np.random.default_rng(2)
    few, many = rng.normal(size=10), rng.normal(size=400)
    m, lo, hi = median_ci(few)
    assert lo <= m <= hi and m == np.median(few)
    _, lo2, hi2 = median_ci(many)
    assert hi2 - lo2 < 0.5 * (hi - lo)


def test_paired_wins_counts_strict_improvements_seed_by_seed():
    assert paired_wins([1.0, 2.0, 3.0, 4.0], [2.0, 2.0, 1.0, 5.0]) == (2, 4)
    with pytest.raises(ValueError, match="same seeds"):
        paired_wins([1.0], [1.0, 2.0])


def test_paired_difference_is_the_median_of_per_seed_differences():
    e, b = np.array([1.0, 5.0, 2.0]), np.array([2.0, 1.0, 4.0])
    assert paired_difference_ci(e, b)[0] == pytest.approx(-1.0)


def test_a_trial_without_a_final_error_is_left_out_and_counted():
    """A flight that aborts on its first frame has no final error (NaN): the condition's
    median, the paired comparison and the JSON use the others and say how many are missing."""
    from pathlib import Path

    from vpm_taichi.commands import FlyReport
    from vpm_taichi.flight import FlightLog

    target = np.array([3.5, 0.0, 0.785, 0.0, 0.5, -0.5, 0.0])

    def log(cond, seed, dist):
        f = FlightLog(cond, seed, "sim", True, 0.01, target)
        if dist is not None:
            f.truth.append(target + [dist, 0, 0, 0, 0, 0, 0])
        return f

    runs = {
        "uncompensated": [log("uncompensated", s, d) for s, d in enumerate([0.4, 0.5, 0.6])],
        "compensated": [log("compensated", s, d) for s, d in enumerate([None, 0.1, 0.7])],
    }
    report = FlyReport("m.yaml", True, 3, runs, Path("o"), None)
    js = report.to_json()
    c = js["conditions"]["compensated"]
    assert c["no_final_error"] == 1 and c["median_m"] == pytest.approx(0.4)
    p = js["paired_vs_uncompensated"]["compensated"]
    assert (p["wins"], p["seeds"]) == (1, 2)  # seed 0 is left out, not counted as a loss
    assert "(1 of 3 with no final error: aborted)" in report.summary()


def test_conditions_that_flew_different_seeds_are_paired_on_the_shared_ones():
    """A run ended by a fault flies one condition fewer seeds: the comparison was dropped
    (the seed lists differed); it is made on the seeds both flew."""
    from pathlib import Path

    from vpm_taichi.commands import FlyReport
    from vpm_taichi.flight import FlightLog

    target = np.zeros(7)

    def log(cond, seed, dist):
        f = FlightLog(cond, seed, "sim", True, 0.01, target)
        f.truth.append(target + [dist, 0, 0, 0, 0, 0, 0])
        return f

    runs = {
        "uncompensated": [log("uncompensated", s, d) for s, d in enumerate([0.4, 0.5, 0.6, 0.7])],
        "compensated": [log("compensated", s, d) for s, d in enumerate([0.1, 0.6, 0.2])],
    }
    p = FlyReport("m.yaml", True, 4, runs, Path("o"), None).to_json()["paired_vs_uncompensated"]
    assert (p["compensated"]["wins"], p["compensated"]["seeds"]) == (2, 3)
    assert p["compensated"]["median_delta_m"] == pytest.approx(-0.3)


def test_vpm_compare_pairs_two_runs_by_seed(tmp_path):
    """Two `vpm fly --json` files (as FlyReport writes them): paired on the seeds both flew
    to a final error, per condition both have; not such a file is one line, exit 2."""
    import json
    from pathlib import Path

    from typer.testing import CliRunner

    from cli import app, write_json
    from vpm_taichi.commands import FlyReport
    from vpm_taichi.flight import FlightLog

    target = np.array([3.5, 0.0, 0.785, 0.0, 0.5, -0.5, 0.0])

    def run(path, dists, seed0=0):
        logs = []
        for s, d in enumerate(dists, seed0):
            f = FlightLog("undisturbed", s, "sim", True, 0.01, target)
            if d is not None:
                f.truth.append(target + [d, 0, 0, 0, 0, 0, 0])
            logs.append(f)
        write_json(
            path,
            FlyReport("m.yaml", True, len(dists), {"undisturbed": logs}, Path("o"), None).to_json(),
        )

    a, b = tmp_path / "a.json", tmp_path / "b.json"
    run(a, [0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80])
    run(b, [0.30, 0.35, 0.40, 0.45, 0.55, 0.60, None, 0.70, 0.10], seed0=1)  # seeds 1..9
    out = tmp_path / "c.json"
    res = CliRunner().invoke(app, ["compare", str(a), str(b), "--json", str(out)])
    assert res.exit_code == 0, res.stderr
    row = json.loads(out.read_text())["conditions"][0]
    # seeds 1–6 (7 has no final error in b, 8 and 9 are not in a): b − a = +0.10, +0.05,
    # 0, −0.05, −0.05, −0.10
    assert (row["seeds"], row["after_better"], row["equal"]) == (6, 3, 1)
    assert row["median_delta_m"] == pytest.approx(-0.025)
    assert row["delta_ci_m"] == pytest.approx([-0.1, 0.1])  # n = 6: [min, max]
    assert "undisturbed" in res.stdout
    bad = tmp_path / "x.json"
    bad.write_text('{"rows": []}')
    res = CliRunner().invoke(app, ["compare", str(a), str(bad)])
    assert res.exit_code == 2 and "not the --json of vpm fly" in res.stderr
