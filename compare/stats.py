"""Statistics of a suite per (scenario, controller) and metric, and paired comparisons.

- mean, median and a seeded percentile-bootstrap 95 % confidence interval of the mean;
- the violation rate with its Wilson score interval (scipy); a rate metric (``violated``) is
  summarised by these columns only, never a second time as a mean;
- paired comparison against a baseline controller: the runs of one scenario are matched
  by seed (every controller runs the same cases with the same seed, see ``compare.suite``),
  Wilcoxon signed-rank test (scipy) on the differences and the matched-pairs rank-biserial
  correlation as effect size; the paired violation outcomes get an exact McNemar test; every
  p-value of the paired table is also given Benjamini-Hochberg adjusted over that table's tests.
Runs with status ``error`` have no metrics and are left out; the count of runs each cell
summarises is reported with it. Non-finite values (``J_paper`` = inf after a violation) stay
in the mean and median (which then read inf) and are dropped from paired tests.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
from scipy import stats as sps

from lanebench.compare.metrics import METRIC
from lanebench.compare.tables import TAINTED, check_metrics, format_cell, numeric
from lanebench.plants.errors import LanebenchError

CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 20240  # default seed of the bootstrap resampling
STAT_METRICS = ("time_outside", "max_excursion", "min_margin", "rms_pos", "J_quad", "J_paper", "updates",
                "compute_p50_ms")  # the default selection; what each one is comes from compare.metrics.METRIC


def bootstrap_ci(values, confidence: float = CONFIDENCE, resamples: int = BOOTSTRAP_RESAMPLES,
                 seed: int = BOOTSTRAP_SEED, statistic=np.mean) -> tuple[float, float]:
    """Percentile-bootstrap confidence interval of ``statistic`` (default the mean; e.g. np.median) of ``values``.

    ``resamples`` resamples of size n drawn with replacement by numpy's default generator seeded
    with ``seed``; the interval is the (1 - c)/2 and (1 + c)/2 percentiles of the resampled statistics
    (``statistic(sample, axis=1)``). NaN for an empty sample and for one with a non-finite value.
    """
    x = np.asarray(values, dtype=float)
    if x.size == 0 or not np.isfinite(x).all():
        return math.nan, math.nan
    if x.size == 1 or np.all(x == x[0]):
        return float(x[0]), float(x[0])
    rng = np.random.default_rng(seed)
    means = np.empty(resamples)
    block = max(1, 2_000_000 // x.size)  # bound the index matrix to ~16 MB
    for lo in range(0, resamples, block):
        n = min(block, resamples - lo)
        means[lo:lo + n] = statistic(x[rng.integers(0, x.size, (n, x.size))], axis=1)
    alpha = 1.0 - confidence
    lo, hi = np.percentile(means, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lo), float(hi)


def bca_ci(values, confidence: float = CONFIDENCE, resamples: int = BOOTSTRAP_RESAMPLES,
           seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Bias-corrected and accelerated (BCa) bootstrap interval of the mean: scipy.stats.bootstrap with
    method="BCa", ``resamples`` resamples from numpy's generator seeded with ``seed``. The degenerate
    cases as in ``bootstrap_ci`` (NaN for none or a non-finite value; a constant sample is its value)."""
    x = np.asarray(values, dtype=float)
    if x.size == 0 or not np.isfinite(x).all():
        return math.nan, math.nan
    if x.size == 1 or np.all(x == x[0]):
        return float(x[0]), float(x[0])
    with warnings.catch_warnings():  # scipy warns when the acceleration is undefined; the interval says NaN
        warnings.simplefilter("ignore")
        ci = sps.bootstrap((x,), np.mean, n_resamples=resamples, confidence_level=confidence, method="BCa",
                           random_state=np.random.default_rng(seed)).confidence_interval
    return float(ci.low), float(ci.high)


CI_METHODS = {"percentile": bootstrap_ci, "bca": bca_ci}  # table --stats --ci


def wilson(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (NaN, NaN for n = 0), scipy's
    ``binomtest(k, n).proportion_ci(method="wilson")``:
    (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n), z the normal quantile.
    """
    if n == 0:
        return math.nan, math.nan
    ci = sps.binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def bh_adjust(p) -> np.ndarray:
    """Benjamini-Hochberg adjusted p-values (scipy.stats.false_discovery_control) over the finite
    entries of ``p``; NaN stays NaN and does not count as a test."""
    p = np.asarray(p, dtype=float)
    out = np.full(p.shape, math.nan)
    ok = np.isfinite(p)
    if ok.any():
        out[ok] = sps.false_discovery_control(p[ok], method="bh")
    return out


def stats_note(ci: str = "percentile", bold: bool = True) -> str:
    """What the cells of the statistics table are (its caption); ``bold``: best cells are marked."""
    method = {"percentile": "percentile", "bca": "BCa"}[ci]
    return (f"Per (scenario, controller): n runs with metrics (status ok or diverged); mean with a {method}-bootstrap "
            f"{CONFIDENCE:.0%} CI ({BOOTSTRAP_RESAMPLES} resamples), median; violation rate (fraction of runs) with "
            f"the Wilson {CONFIDENCE:.0%} interval" + ("; bold: best of the column within its scenario." if bold else "."))


def _summarised(metrics) -> list[str]:
    """The metrics given per-metric columns: rate metrics are the violation-rate columns already."""
    return [m for m in metrics if not METRIC[m].rate]


def mcnemar_exact(a, b) -> tuple[int, int, float]:
    """Exact McNemar test of paired binary outcomes a, b (e.g. lane left per seed under two rows):
    (n_ab, n_ba, two-sided p), n_ab = pairs with a true and b false; p = scipy's exact binomial test of
    n_ab successes in n_ab + n_ba trials at 1/2 (1 when there is no discordant pair)."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise LanebenchError(f"McNemar: {a.size} and {b.size} outcomes are not paired")
    n_ab, n_ba = int((a & ~b).sum()), int((~a & b).sum())
    p = float(sps.binomtest(n_ab, n_ab + n_ba, 0.5).pvalue) if n_ab + n_ba else 1.0
    return n_ab, n_ba, p


def rank_biserial(d) -> float:
    """Matched-pairs rank-biserial correlation of differences d: (W+ - W-) / (W+ + W-).

    Ranks of |d| over the non-zero differences (ties get average ranks); +1 when every
    difference is positive, -1 when every one is negative; NaN when all are zero.
    """
    d = np.asarray(d, dtype=float)
    d = d[d != 0]
    if d.size == 0:
        return math.nan
    ranks = sps.rankdata(np.abs(d))
    w_plus, w_minus = ranks[d > 0].sum(), ranks[d < 0].sum()
    return float((w_plus - w_minus) / (w_plus + w_minus))


def wilcoxon(d) -> tuple[float, float]:
    """(statistic, two-sided p) of scipy's Wilcoxon signed-rank test on the differences d.

    (NaN, NaN) for no pairs; (0, 1) when every difference is zero (the controllers agree exactly).
    """
    d = np.asarray(d, dtype=float)
    if d.size == 0:
        return math.nan, math.nan
    if np.all(d == 0):
        return 0.0, 1.0
    with warnings.catch_warnings():  # scipy warns about ties and small samples; the p-value is what it is
        warnings.simplefilter("ignore")
        res = sps.wilcoxon(d)
    return float(res.statistic), float(res.pvalue)


def _groups(summary: pd.DataFrame):
    done = summary[summary["status"] != "error"]
    for key, group in summary.groupby(["scenario", "controller"], sort=False):
        yield key, group, done.loc[done.index.intersection(group.index)]


def describe(summary: pd.DataFrame, metrics=STAT_METRICS, seed: int = BOOTSTRAP_SEED,
             ci: str = "percentile") -> pd.DataFrame:
    """One row per (scenario, controller): runs, failed (not ok), errored, diverged, n (runs with metrics),
    the violation rate with its Wilson interval, and <metric>_mean, _ci_lo, _ci_hi, _median, _n (values
    summarised) for each metric that is not a rate (``violated`` is the violation_* columns). All numbers.
    ``ci``: the bootstrap interval of the mean, ``percentile`` (default) or ``bca``."""
    check_metrics(summary, metrics)
    rows = []
    for (scenario, controller), group, done in _groups(summary):
        n = len(done)
        k = int(np.nansum(numeric(done["violated"]))) if n else 0
        lo, hi = wilson(k, n)
        row = {"scenario": scenario, "controller": controller, "runs": len(group),
               "failed": int((group["status"] != "ok").sum()), "errored": int((group["status"] == "error").sum()),
               "diverged": int((group["status"] == "diverged").sum()), "n": n, "violations": k,
               "violation_rate": k / n if n else math.nan, "violation_lo": lo, "violation_hi": hi}
        for m in _summarised(metrics):
            x = numeric(done[m])
            x = x[~np.isnan(x)]
            row[f"{m}_mean"] = float(x.mean()) if x.size else math.nan
            row[f"{m}_ci_lo"], row[f"{m}_ci_hi"] = CI_METHODS[ci](x, seed=seed)
            row[f"{m}_median"] = float(np.median(x)) if x.size else math.nan
            row[f"{m}_n"] = int(x.size)
        rows.append(row)
    return pd.DataFrame(rows)


def check_baseline(summary: pd.DataFrame, baseline: str) -> None:
    """LanebenchError unless ``baseline`` is a controller id of these results."""
    if baseline not in set(summary["controller"]):
        raise LanebenchError(f"--baseline: no controller {baseline!r} in these results; "
                             f"known: {', '.join(dict.fromkeys(summary['controller']))}")


def paired(summary: pd.DataFrame, baseline: str, metrics=STAT_METRICS) -> pd.DataFrame:
    """Each controller vs ``baseline`` per scenario and metric, pairs matched by seed.

    Columns: scenario, controller, metric, test, pairs, median_diff (controller - baseline), statistic,
    p_value, p_bh (Benjamini-Hochberg adjusted over all rows), effect. The first row of each
    (scenario, controller) is ``violated`` (always tested): exact McNemar, statistic = pairs where only the
    controller left the lane, effect = difference of the violation rates over the pairs. Other metrics:
    Wilcoxon signed-rank, effect = rank-biserial r of controller - baseline (> 0: the controller's values
    are larger).
    """
    check_baseline(summary, baseline)
    done = summary[summary["status"] != "error"]
    rows = []
    for scenario, sgroup in done.groupby("scenario", sort=False):
        base = sgroup[sgroup["controller"] == baseline].set_index("seed")
        if base.index.has_duplicates:
            raise LanebenchError(f"scenario {scenario!r}: baseline {baseline!r} has repeated seeds; "
                                 "pairs cannot be matched")
        for controller, group in sgroup.groupby("controller", sort=False):
            if controller == baseline:
                continue
            other = group.set_index("seed")
            common = other.index.intersection(base.index)
            key = {"scenario": scenario, "controller": controller}
            a, b = numeric(other.loc[common, "violated"]), numeric(base.loc[common, "violated"])
            n_ab, n_ba, p = mcnemar_exact(a == 1, b == 1)
            rows.append({**key, "metric": "violated", "test": "McNemar exact", "pairs": int(common.size),
                         "median_diff": math.nan, "statistic": float(n_ab), "p_value": p,
                         "effect": (n_ab - n_ba) / common.size if common.size else math.nan})
            for m in _summarised(metrics):
                with np.errstate(invalid="ignore"):  # inf - inf: dropped below
                    d = numeric(other.loc[common, m]) - numeric(base.loc[common, m])
                d = d[np.isfinite(d)]
                stat, p = wilcoxon(d)
                rows.append({**key, "metric": m, "test": "Wilcoxon", "pairs": int(d.size),
                             "median_diff": float(np.median(d)) if d.size else math.nan,
                             "statistic": stat, "p_value": p, "effect": rank_biserial(d)})
    table = pd.DataFrame(rows, columns=["scenario", "controller", "metric", "test", "pairs", "median_diff",
                                        "statistic", "p_value", "effect"])
    table.insert(8, "p_bh", bh_adjust(table["p_value"]))
    return table


def paired_note(pairs: pd.DataFrame, baseline: str) -> str:
    """The paired table's header line: what is tested and the multiple-comparison correction."""
    return (f"Paired comparison against {baseline} (pairs matched by scenario and seed; difference = controller "
            "- baseline): exact McNemar test on the violation outcomes (effect = difference of violation rates), "
            "Wilcoxon signed-rank test (two-sided) on the other metrics (effect = rank-biserial r); "
            f"p (BH) = Benjamini-Hochberg adjusted over the {int(np.isfinite(pairs['p_value']).sum())} tests "
            "of this table.")


def _fmt(x: float) -> str:
    return format_cell(float(x))


def _best(values: pd.Series, higher: bool) -> pd.Series:
    """True where a value is the best of its column (ties all marked; NaN never)."""
    v = values.astype(float)
    if v.isna().all():
        return pd.Series(False, index=v.index)
    target = v.max() if higher else v.min()
    return v == target


def stats_table(desc: pd.DataFrame, metrics=STAT_METRICS, violation: bool = True) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The describe() frame as a table of text cells and the mask of best cells per column and scenario.

    Columns: scenario, controller, n (runs each cell summarises), errored and diverged (run counts),
    violation rate [Wilson 95 %] (if ``violation``), then per metric its mean [bootstrap 95 % CI] and median.
    A row with an errored or diverged run has its cells marked TAINTED and is never the best of a column.
    """
    cells = pd.DataFrame({"scenario": desc["scenario"], "controller": desc["controller"], "n": desc["n"],
                          "errored": desc["errored"], "diverged": desc["diverged"]})
    bold = pd.DataFrame(False, index=desc.index, columns=list(cells.columns))
    clean = (desc["errored"] == 0) & (desc["diverged"] == 0)
    groups = desc.groupby("scenario", sort=False).groups
    columns = []
    metrics = _summarised(metrics)
    if violation:
        cells["violation rate [95% CI]"] = [f"{_fmt(r)} [{_fmt(lo)}, {_fmt(hi)}]" for r, lo, hi in
                                            zip(desc["violation_rate"], desc["violation_lo"], desc["violation_hi"])]
        columns.append(("violation rate [95% CI]", "violation_rate", False))
    for m in metrics:
        mean_col, med_col = f"{m} mean [95% CI]", f"{m} median"
        cells[mean_col] = [f"{_fmt(v)} [{_fmt(lo)}, {_fmt(hi)}]" for v, lo, hi in
                           zip(desc[f"{m}_mean"], desc[f"{m}_ci_lo"], desc[f"{m}_ci_hi"])]
        cells[med_col] = [_fmt(v) for v in desc[f"{m}_median"]]
        higher = METRIC[m].higher_is_better
        columns += [(mean_col, f"{m}_mean", higher), (med_col, f"{m}_median", higher)]
    for col, source, higher in columns:
        bold[col] = False
        for idx in groups.values():
            if len(idx) > 1:
                bold.loc[idx, col] = _best(desc.loc[idx, source].where(clean[idx]), higher)
        cells[col] = cells[col].where(clean, cells[col] + TAINTED)
    return cells, bold[cells.columns]


def long_stats_table(desc: pd.DataFrame, metrics=STAT_METRICS) -> pd.DataFrame:
    """The describe() frame with one row per (scenario, controller, metric): n, mean or rate, its 95 % CI
    and the median (``table --layout long``: as narrow as a table of four numbers, however many metrics).
    The violation rate comes first, its CI the Wilson interval."""
    rows = []
    for r in desc.to_dict("records"):
        key = {"scenario": r["scenario"], "controller": r["controller"]}
        rows.append({**key, "metric": METRIC["violated"].header, "n": r["n"], "mean": _fmt(r["violation_rate"]),
                     "95% CI": f"[{_fmt(r['violation_lo'])}, {_fmt(r['violation_hi'])}]", "median": "–"})
        for m in _summarised(metrics):
            rows.append({**key, "metric": METRIC[m].header, "n": r[f"{m}_n"], "mean": _fmt(r[f"{m}_mean"]),
                         "95% CI": f"[{_fmt(r[f'{m}_ci_lo'])}, {_fmt(r[f'{m}_ci_hi'])}]",
                         "median": _fmt(r[f"{m}_median"])})
    return pd.DataFrame(rows)


def paired_table(pairs: pd.DataFrame) -> pd.DataFrame:
    """The paired() frame as text cells: test, pairs, median difference, p, BH-adjusted p and effect."""
    return pd.DataFrame({"scenario": pairs["scenario"], "controller": pairs["controller"], "metric": pairs["metric"],
                         "test": pairs["test"], "pairs": pairs["pairs"],
                         "median diff": [_fmt(v) for v in pairs["median_diff"]],
                         "p": [_fmt(v) for v in pairs["p_value"]], "p (BH)": [_fmt(v) for v in pairs["p_bh"]],
                         "effect": [_fmt(v) for v in pairs["effect"]]})
