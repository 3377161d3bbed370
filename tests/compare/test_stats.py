"""Statistics against scipy and hand-checked values."""

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

from lanebench.compare import stats
from lanebench.compare.tables import render
from lanebench.plants.errors import LanebenchError


def test_bootstrap_matches_scipy_percentile_bootstrap():
    x = np.random.default_rng(1).exponential(2.0, 60)
    lo, hi = stats.bootstrap_ci(x, resamples=20000, seed=3)
    ref = sps.bootstrap((x,), np.mean, n_resamples=20000, method="percentile", confidence_level=0.95,
                        random_state=np.random.default_rng(4)).confidence_interval
    # two independent Monte Carlo estimates of the same percentiles
    assert lo == pytest.approx(ref.low, abs=0.03 * x.std())
    assert hi == pytest.approx(ref.high, abs=0.03 * x.std())
    assert lo < x.mean() < hi
    assert stats.bootstrap_ci(x, seed=3) == stats.bootstrap_ci(x, seed=3)  # seeded
    assert stats.bootstrap_ci(x, seed=3) != stats.bootstrap_ci(x, seed=4)


def test_bootstrap_of_the_median_matches_scipy():
    x = np.random.default_rng(2).exponential(2.0, 51)
    lo, hi = stats.bootstrap_ci(x, resamples=20000, seed=3, statistic=np.median)
    ref = sps.bootstrap((x,), np.median, n_resamples=20000, method="percentile", confidence_level=0.95,
                        random_state=np.random.default_rng(4)).confidence_interval
    assert lo == pytest.approx(ref.low, abs=0.05 * x.std())
    assert hi == pytest.approx(ref.high, abs=0.05 * x.std())
    # the percentiles of resampled medians are order statistics of the sample itself (n odd)
    assert lo in x and hi in x and lo < np.median(x) < hi


def test_mcnemar_exact_hand_checked():
    # 2 pairs (True, False), 7 pairs (False, True), 11 concordant: p = 2 P(X <= 2), X ~ Bin(9, 1/2)
    a = [True] * 2 + [False] * 7 + [True] * 5 + [False] * 6
    b = [False] * 2 + [True] * 7 + [True] * 5 + [False] * 6
    n_ab, n_ba, p = stats.mcnemar_exact(a, b)
    assert (n_ab, n_ba) == (2, 7)
    assert p == pytest.approx(2 * sum(math.comb(9, k) for k in range(3)) / 2 ** 9, rel=1e-12)
    assert stats.mcnemar_exact(a, a) == (0, 0, 1.0)
    with pytest.raises(LanebenchError, match="not paired"):
        stats.mcnemar_exact([True], [True, False])


def test_bootstrap_degenerate_samples():
    assert stats.bootstrap_ci([2.5, 2.5, 2.5]) == (2.5, 2.5)
    assert all(math.isnan(v) for v in stats.bootstrap_ci([]))
    # a two-point sample {0, 1} of size 2: resampled means are 0, 0.5, 1 with probabilities 1/4, 1/2, 1/4
    lo, hi = stats.bootstrap_ci([0.0, 1.0], resamples=4000)
    assert (lo, hi) == (0.0, 1.0)


@pytest.mark.parametrize("k, n", [(0, 10), (3, 10), (10, 10), (1, 200), (57, 200), (199, 200)])
def test_wilson_matches_scipy(k, n):
    ref = sps.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    lo, hi = stats.wilson(k, n)
    assert lo == pytest.approx(ref.low, abs=1e-12)
    assert hi == pytest.approx(ref.high, abs=1e-12)


def test_wilson_hand_value():
    # k = 0: upper bound z^2 / (n + z^2); z = 1.959964
    z2 = 1.959963984540054 ** 2
    assert stats.wilson(0, 10) == (0.0, pytest.approx(z2 / (10 + z2), rel=1e-12))


def test_wilcoxon_and_rank_biserial_hand_checked():
    d = [1.0, 2.0, -3.0, 4.0, 5.0]
    # ranks of |d| are 1..5; W+ = 12, W- = 3; r = (12 - 3) / 15
    assert stats.rank_biserial(d) == pytest.approx(0.6)
    stat, p = stats.wilcoxon(d)
    # exact null: 32 equally likely sign patterns, 5 of them have W- <= 3 ({}, {1}, {2}, {3}, {1, 2})
    assert stat == 3.0 and p == pytest.approx(2 * 5 / 32)
    assert stats.rank_biserial([1, 2, 3]) == 1.0 and stats.rank_biserial([-1, -2]) == -1.0
    assert stats.wilcoxon([0.0, 0.0]) == (0.0, 1.0)
    assert math.isnan(stats.rank_biserial([0.0]))


def make_summary():
    rng = np.random.default_rng(0)
    rows = []
    seeds = rng.permutation(40)
    for c, shift in (("base", 0.0), ("better", -0.5), ("same", 0.0)):
        for s in seeds:
            val = float(s) + shift
            rows.append({"run_id": f"{c}{s}", "suite": "t", "scenario": "sc", "controller": c, "seed": int(s),
                         "status": "ok", "violated": bool(s % 4 == 0) if c != "better" else False,
                         "J_quad": val, "min_margin": -val, "updates": 10})
        rng.shuffle(seeds)  # rows of each controller in a different order: pairing must use the seed
    return pd.DataFrame(rows)


def test_describe_and_paired_on_a_hand_built_summary():
    summary = make_summary()
    desc = stats.describe(summary, ("J_quad", "min_margin")).set_index("controller")
    assert desc.loc["base", "n"] == 40 and desc.loc["base", "violations"] == 10
    assert desc.loc["base", "J_quad_mean"] == pytest.approx(19.5)
    assert desc.loc["base", "J_quad_median"] == pytest.approx(19.5)
    assert (desc.loc["base", "violation_lo"], desc.loc["base", "violation_hi"]) == stats.wilson(10, 40)
    pairs = stats.paired(summary, "base", ("J_quad",)).set_index("controller")
    # "better" is exactly 0.5 lower on every pair: all differences negative
    assert pairs.loc["better", "pairs"] == 40
    assert pairs.loc["better", "median_diff"] == pytest.approx(-0.5)
    assert pairs.loc["better", "effect"] == -1.0
    assert pairs.loc["better", "p_value"] == pytest.approx(sps.wilcoxon(np.full(40, -0.5)).pvalue)
    assert pairs.loc["same", "p_value"] == 1.0 and pairs.loc["same", "median_diff"] == 0.0


def test_errored_runs_are_not_summarised():
    summary = make_summary()
    summary.loc[summary.index[:5], "status"] = "error"
    desc = stats.describe(summary, ("J_quad",)).set_index("controller")
    assert desc.loc["base", "runs"] == 40 and desc.loc["base", "n"] == 35 and desc.loc["base", "failed"] == 5


def test_tables_mark_the_best_cell_per_column():
    desc = stats.describe(make_summary(), ("J_quad", "min_margin"))
    cells, bold = stats.stats_table(desc, ("J_quad", "min_margin"))
    row = {c: i for i, c in enumerate(cells["controller"])}
    assert bold.loc[row["better"], "J_quad mean [95% CI]"]  # lowest J_quad
    assert not bold.loc[row["base"], "J_quad mean [95% CI]"]
    # min_margin = -J_quad: higher is better, so "better" wins it too; "base" and "same" tie on both columns
    assert bold.loc[row["better"], "min_margin mean [95% CI]"] and bold.loc[row["better"], "min_margin median"]
    assert not bold.loc[row["base"], "min_margin median"] and not bold.loc[row["same"], "min_margin median"]
    assert bold.loc[row["better"], "violation rate [95% CI]"]  # 0 violations
    assert list(cells["n"]) == [40, 40, 40]
    md = render(cells, "md", bold)
    assert md.count("**") == 2 * int(bold.to_numpy().sum())
    tex = render(cells, "latex", bold)
    assert tex.count(r"\textbf{") == int(bold.to_numpy().sum())
    assert r"J\_quad mean [95\% CI]" in tex


def test_a_diverged_or_errored_row_is_marked_counted_and_never_bold():
    summary = make_summary()
    better = summary.index[summary["controller"] == "better"]
    summary.loc[better[:1], "status"] = "diverged"  # "better" has the lowest J_quad (by 0.5 on every seed)
    summary.loc[summary.index[summary["controller"] == "same"][:2], "status"] = "error"
    desc = stats.describe(summary, ("J_quad",))
    cells, bold = stats.stats_table(desc, ("J_quad",))
    row = {c: i for i, c in enumerate(cells["controller"])}
    assert (cells.loc[row["better"], "diverged"], cells.loc[row["better"], "errored"]) == (1, 0)
    assert (cells.loc[row["same"], "diverged"], cells.loc[row["same"], "errored"]) == (0, 2)
    assert (cells.loc[row["base"], "diverged"], cells.loc[row["base"], "errored"]) == (0, 0)
    for col in ("J_quad mean [95% CI]", "J_quad median", "violation rate [95% CI]"):
        assert not bold.loc[row["better"], col] and not bold.loc[row["same"], col]
        assert cells.loc[row["better"], col].endswith(stats.TAINTED) and cells.loc[row["same"], col].endswith(" †")
        assert not cells.loc[row["base"], col].endswith(stats.TAINTED)
    assert bold.loc[row["base"], "J_quad mean [95% CI]"]  # the only clean row is the best of what is left
