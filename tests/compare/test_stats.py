"""Statistics against scipy and hand-checked values."""

import math
import shutil
import subprocess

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


def wilson_formula(k, n, z=1.959963984540054):
    """The Wilson score interval written out: (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)."""
    p = k / n
    centre, half = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


def test_wilson_is_the_closed_form_to_1e15():
    """stats.wilson (scipy's binomtest(...).proportion_ci(method="wilson")) against the formula, every k of
    n = 1..200; the ends are exactly 0 and 1."""
    worst = 0.0
    for n in range(1, 201):
        for k in range(n + 1):
            (lo, hi), (flo, fhi) = stats.wilson(k, n), wilson_formula(k, n)
            worst = max(worst, abs(lo - flo), abs(hi - fhi))
        assert stats.wilson(0, n)[0] == 0.0 and stats.wilson(n, n)[1] == 1.0
    assert worst < 1e-15


def test_bh_adjust_hand_case():
    """Benjamini-Hochberg on p = (0.01, 0.04, 0.03, 0.5) (m = 4): sorted 0.01, 0.03, 0.04, 0.5 times m/rank
    = 0.04, 0.06, 0.0533, 0.5, then the running minimum from the top: 0.04, 0.0533, 0.0533, 0.5."""
    got = stats.bh_adjust([0.01, 0.04, 0.03, math.nan, 0.5])
    np.testing.assert_allclose(got[[0, 1, 2, 4]], [0.04, 0.16 / 3, 0.16 / 3, 0.5], rtol=1e-12)
    assert math.isnan(got[3])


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
    table = stats.paired(summary, "base", ("J_quad",))
    pairs = table[table["metric"] == "J_quad"].set_index("controller")
    # "better" is exactly 0.5 lower on every pair: all differences negative
    assert pairs.loc["better", "pairs"] == 40
    assert pairs.loc["better", "median_diff"] == pytest.approx(-0.5)
    assert pairs.loc["better", "effect"] == -1.0
    assert pairs.loc["better", "p_value"] == pytest.approx(sps.wilcoxon(np.full(40, -0.5)).pvalue)
    assert pairs.loc["same", "p_value"] == 1.0 and pairs.loc["same", "median_diff"] == 0.0
    # violations: base has seeds 0, 4, ..., 36 (10); "better" none, "same" the same ones
    viol = table[table["metric"] == "violated"].set_index("controller")
    assert (viol.loc["better", "test"], viol.loc["better", "statistic"]) == ("McNemar exact", 0.0)
    assert viol.loc["better", "p_value"] == pytest.approx(2 * 0.5 ** 10)
    assert viol.loc["better", "effect"] == pytest.approx(-10 / 40)
    assert (viol.loc["same", "p_value"], viol.loc["same", "effect"]) == (1.0, 0.0)
    np.testing.assert_allclose(table["p_bh"], sps.false_discovery_control(table["p_value"]), rtol=1e-12)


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


def test_violation_rate_is_shown_once():
    desc = stats.describe(make_summary(), ("violated", "J_quad"))
    assert not [c for c in desc.columns if c.startswith("violated_")]
    cells, _ = stats.stats_table(desc, ("violated", "J_quad"))
    assert [c for c in cells.columns if "violat" in c] == ["violation rate [95% CI]"]


def test_latex_escapes_every_special_and_is_a_complete_float():
    """A controller id with every special: escaped once each; the float has caption, label, booktabs rules."""
    from lanebench.compare.tables import latex_cell, latex_escape
    nasty = "a#b$c{d}e~f^g_h&i%j\\k"
    assert latex_escape(nasty) == (r"a\#b\$c\{d\}e\textasciitilde{}f\textasciicircum{}g\_h\&i\%j"
                                   r"\textbackslash{}k")
    table = pd.DataFrame({"scenario": ["s_1"], "controller": [nasty], "J_quad": [-0.5], "rng": ["-2 [-inf, 1e-05]"]})
    tex = render(table, "latex", note="Medians 50% of #runs.", label="tab:x_y")
    body = tex.split(r"\midrule")[1]
    assert latex_escape(nasty) in body and r"s\_1" in body
    assert r"$-$0.5" in body and r"$-$2 [$-\infty$, 1e-05]" in body  # math minus, not the exponent's
    assert r"\caption{Medians 50\% of \#runs.}" in tex and r"\label{tab:x-y}" in tex
    assert r"\resizebox{\ifdim\width>\linewidth\linewidth\else\width\fi}{!}{%" in tex  # only ever down
    for env in ("table", "tabular"):
        assert tex.count(rf"\begin{{{env}}}") == tex.count(rf"\end{{{env}}}") == 1
    # after removing escaped braces, braces balance
    plain = tex.replace(r"\{", "").replace(r"\}", "")
    assert plain.count("{") == plain.count("}")
    assert latex_cell("–") == "--" and latex_cell("lqr-cbf") == "lqr-cbf"
    assert latex_cell("-1 [-2, 0] †") == r"$-$1 [$-$2, 0]~\dag"


def test_latex_tables_split_by_metric_group():
    from lanebench.compare.tables import comparison, latex_tables, metric_groups
    summary = make_summary()
    metrics = ("min_margin", "J_quad", "updates")
    assert metric_groups(metrics) == [("safety", ["min_margin"]), ("tracking and cost", ["J_quad"]),
                                      ("resources", ["updates"])]
    tex = latex_tables(lambda ms, _: (comparison(summary, ms), None), metrics, "Medians.", "tab:t")
    assert tex.count(r"\begin{table}") == 3
    assert [r"\label{tab:t-safety}", r"\label{tab:t-tracking-and-cost}", r"\label{tab:t-resources}"] == [
        line for line in tex.splitlines() if line.startswith(r"\label")]
    assert r"\caption{Tracking and cost. Medians.}" in tex


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex is not installed")
def test_latex_tables_compile_without_overfull_boxes(tmp_path):
    """Every LaTeX table lanebench prints (plain, statistics, paired), in an article: pdflatex succeeds and
    reports no overfull box."""
    from lanebench.compare.tables import LATEX_PREAMBLE, comparison, latex_tables
    summary = make_summary()
    summary.loc[summary.index[:2], "status"] = "diverged"  # cells marked with a dagger
    metrics = ["J_quad", "min_margin", "updates"]
    desc = stats.describe(summary, metrics)
    pairs = stats.paired(summary, "base", metrics)
    tables = [latex_tables(lambda ms, _: (comparison(summary, ms), None), metrics, "Medians.", "tab:plain"),
              latex_tables(lambda ms, t: stats.stats_table(desc, ms, violation=t == "safety"), ["violated", *metrics],
                           stats.stats_note(), "tab:stats"),
              render(stats.paired_table(pairs), "latex", note=stats.paired_note(pairs, "base"), label="tab:paired"),
              render(stats.long_stats_table(desc, metrics), "latex", note=stats.stats_note(bold=False), label="tab:l")]
    doc = "\n".join([r"\documentclass{article}", LATEX_PREAMBLE, r"\begin{document}", *tables, r"\end{document}"])
    (tmp_path / "t.tex").write_text(doc)
    proc = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "t.tex"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    log = (tmp_path / "t.log").read_text(errors="replace")
    assert proc.returncode == 0, log[-2000:]
    assert "Overfull" not in log


def bca_by_hand(x, resamples, rng, c=0.95):
    """Efron's BCa written out: bias z0 from the bootstrap means, acceleration a from the jackknife,
    the percentiles Phi(z0 + (z0 + z) / (1 - a (z0 + z))) of the bootstrap means for z = -+ z_(1+c)/2."""
    boot = x[rng.integers(0, x.size, (resamples, x.size))].mean(axis=1)
    z0 = sps.norm.ppf((boot < x.mean()).mean())
    jack = (x.sum() - x) / (x.size - 1)
    d = jack.mean() - jack
    a = (d ** 3).sum() / (6 * (d ** 2).sum() ** 1.5)
    z = sps.norm.ppf([(1 - c) / 2, (1 + c) / 2])
    return tuple(np.percentile(boot, 100 * sps.norm.cdf(z0 + (z0 + z) / (1 - a * (z0 + z)))))


def test_bca_interval_matches_the_formula_written_out():
    """A skewed sample (exponential, n = 60): scipy's BCa (stats.bca_ci) against the formula with its own
    bootstrap draws; two Monte Carlo estimates of the same endpoints agree within 6 % of the standard error
    (about 3 sd of their Monte Carlo difference; the percentile interval is 10-20 % away).
    BCa moves the interval up against the percentile one (right skew)."""
    x = np.random.default_rng(5).exponential(2.0, 60)
    se = x.std(ddof=1) / math.sqrt(x.size)
    bca = stats.bca_ci(x, resamples=40000, seed=3)
    assert bca == pytest.approx(bca_by_hand(x, 40000, np.random.default_rng(11)), abs=0.06 * se)
    pct = stats.bootstrap_ci(x, resamples=40000, seed=3)
    assert bca[0] > pct[0] and bca[1] > pct[1]
    assert stats.bca_ci([2.5, 2.5]) == (2.5, 2.5) and all(math.isnan(v) for v in stats.bca_ci([1.0, math.inf]))
    summary = make_summary()
    desc = stats.describe(summary, ("J_quad",), ci="bca").set_index("controller")
    base = summary.loc[summary["controller"] == "base", "J_quad"].to_numpy(float)
    assert (desc.loc["base", "J_quad_ci_lo"], desc.loc["base", "J_quad_ci_hi"]) == stats.bca_ci(base)


def test_long_layout_has_one_row_per_metric():
    desc = stats.describe(make_summary(), ("J_quad", "min_margin"))
    long = stats.long_stats_table(desc, ("violated", "J_quad", "min_margin"))
    assert len(long) == 3 * 3 and list(long["metric"][:3]) == ["violation rate", "J_quad", "min margin [m]"]
    base = long[long["controller"] == "base"].set_index("metric")
    assert base.loc["violation rate", "mean"] == "0.25" and base.loc["J_quad", "mean"] == "19.5"
    assert base.loc["J_quad", "n"] == 40 and base.loc["min margin [m]", "median"] == "-19.5"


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
