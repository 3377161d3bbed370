"""Regenerate docs/reproduction.md: the paper's claims (Sec. V) beside what et_adp measures here.

Run from the repository root:

    python bench/reproduce.py [--out lanebench-results/reproduction] [--jobs N] [--doc docs/reproduction.md] [--fresh]

It runs (in the process pool of ``lanebench.compare.runner``, resuming finished runs in --out) the
parts of PLAN: the paper suite's et_adp rows over 50 seeds, the paper-factors suite (basis, gamma,
alpha_1, alpha_2, the guard; 50 seeds), the robustness suite's et_adp rows (200 draws), the
paper-ablations suite (10 seeds), the paper-horizon suite (100 s and 200 s, 20 seeds) and the
falsifier (``lanebench falsify robustness``, CMA-ES, 40 runs per reference and row) on the two rows; draws
Figs. 2-4 for seed 0 with `lanebench plot DIR --run ID`; and writes the Markdown report. Run ids
hash the configuration, not the code: pass --fresh after changing the controller. Nothing in the
report is typed by hand except the fixed prose; every number comes from the stored runs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import brentq

from lanebench import controllers
from lanebench.compare import stats
from lanebench.compare.cli import main as lanebench
from lanebench.compare.runner import run_suite
from lanebench.compare.store import load_trace, read_runs
from lanebench.compare.suite import load_suite
from lanebench.plants import Scenario, cost

SEEDS = 50
PAPER_ROWS = ("et_adp", "et_adp_cbf", "adp_periodic", "et_adp_repaired")
ET_ADP_ROBUST = ("et_adp_cbf", "et_adp_repaired")


@dataclass(frozen=True)
class Part:
    folder: str
    suite: str
    seeds: int | None = None  # None: the suite's own seeds
    only: tuple[str, ...] | None = None
    traces: str | None = None  # None: the suite's trace level; full where this script reads every step

    def load(self):
        return load_suite(self.suite, seeds=self.seeds, traces=self.traces)


PLAN = (Part("paper", "paper", SEEDS, PAPER_ROWS, "full"), Part("factors", "paper-factors"),  # Figs. 2-4
        Part("robustness", "robustness", None, ET_ADP_ROBUST), Part("ablations", "paper-ablations"),
        Part("horizon", "paper-horizon", traces="full"))  # tail_rms: the last 5 s at every step
PAPER = {  # Sec. V of the paper: updates of 20,000 periodic samples, and the lane outcome (Fig. 2)
    "et_adp": (3826, 80.9, "left the lane"),
    "et_adp_cbf": (7763, 61.2, "kept the lane"),
    "adp_periodic": (20000, 0.0, "(not shown)"),
}
LABEL = {"et_adp": "scenario 1: actuator limits only (cbf = false)",
         "et_adp_cbf": "scenario 2: actuator limits + CBF (cbf = true)",
         "adp_periodic": "continuous feedback (every step, cbf = true)",
         "et_adp_repaired": "repaired barrier (look-ahead l = 0.05 m, geometric lane, held s(h))"}


# --- reading the runs ---------------------------------------------------------------------------
def frame(records: list[dict]) -> pd.DataFrame:
    """One row per run: controller id, scenario id, seed, status, run id, metrics and diagnostics (diag_*)."""
    rows = []
    for r in records:
        row = {"controller": r["controller_id"], "scenario": r["scenario_id"], "seed": r["seed"],
               "status": r["status"], "run_id": r["run_id"]}
        for key, value in {**r.get("metrics", {}), **{f"diag_{k}": v for k, v in r.get("diagnostics", {}).items()}}.items():
            row[key] = float(value) if isinstance(value, str) and value in ("inf", "-inf", "nan") else value
        rows.append(row)
    return pd.DataFrame(rows)


def load_part(out: Path, part: Part) -> pd.DataFrame:
    """The stored runs of one part that belong to its suite (in suite order; other runs in the folder are ignored)."""
    specs = [s for s in part.load().runs() if part.only is None or s.controller_id in part.only]
    order = {s.run_id: i for i, s in enumerate(specs)}
    records = sorted((r for r in read_runs(out / part.folder) if r["run_id"] in order), key=lambda r: order[r["run_id"]])
    df = frame(records)
    df["part"] = part.folder
    return df


def rows_of(df: pd.DataFrame, cid: str, scenario: str | None = None) -> pd.DataFrame:
    g = df[df.controller == cid]
    return g if scenario is None else g[g.scenario == scenario]


# --- formatting ---------------------------------------------------------------------------------
def _num(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.3g}"


def _p(p: float) -> str:
    return "–" if math.isnan(p) else f"{p:.2g}" if p >= 1e-4 else "<1e-4"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def values(g: pd.DataFrame, col: str) -> np.ndarray:
    x = pd.to_numeric(g[col], errors="coerce").to_numpy(dtype=float)
    return x[~np.isnan(x)]


def med_iqr(g: pd.DataFrame, col: str) -> str:
    """Median [25th-75th percentile]."""
    x = values(g, col)
    if not x.size:
        return "–"
    # with an inf in the sample (a diverged run) interpolation gives nan: take the nearest order statistics
    q1, q2, q3 = np.percentile(x, [25, 50, 75], method="linear" if np.isfinite(x).all() else "nearest")
    return f"{_num(q2)} [{_num(q1)}–{_num(q3)}]"


def median_ci(g: pd.DataFrame, col: str) -> str:
    """Seeded percentile-bootstrap 95 % interval of the median (compare.stats.bootstrap_ci)."""
    lo, hi = stats.bootstrap_ci(values(g, col), statistic=np.median)
    return "–" if math.isnan(lo) else f"[{_num(lo)}, {_num(hi)}]"


def left_rate(g: pd.DataFrame) -> str:
    """k/n runs that left the lane, k/n in %, Wilson 95 % interval."""
    done = g[g.status != "error"]
    k, n = int(done["violated"].astype(bool).sum()), len(done)
    lo, hi = stats.wilson(k, n)
    return f"{k}/{n} ({100 * k / n:.0f} %, [{100 * lo:.0f}, {100 * hi:.0f}] %)" if n else "–"


def median(g: pd.DataFrame, col: str) -> float:
    x = values(g, col)
    return float(np.median(x)) if x.size else math.nan


def left(g: pd.DataFrame) -> int:
    return int(g["violated"].astype(bool).sum())


SUMMARY_HEADER = ["events: median [IQR]", "95 % CI of the median", "left the lane (Wilson 95 %)",
                  "time outside [s]: median [IQR]", "RMS pos. [m]: median [IQR]", "not ok"]


def summary_cells(g: pd.DataFrame) -> list[str]:
    """The columns of SUMMARY_HEADER for the runs g of one row."""
    return [med_iqr(g, "diag_events"), median_ci(g, "diag_events"), left_rate(g), med_iqr(g, "time_outside"),
            med_iqr(g, "rms_pos"), f"{int((g.status != 'ok').sum())}"]


def paired(base: pd.DataFrame, other: pd.DataFrame) -> tuple[str, str]:
    """(exact McNemar on lane verdicts, Wilcoxon on events) of ``other`` against ``base``, runs matched
    by (scenario, seed): "left only in other / only in base, p" and "median difference, p"."""
    a, b = base.set_index(["scenario", "seed"]), other.set_index(["scenario", "seed"])
    common = a.index.intersection(b.index)
    if not len(common):
        return "–", "–"
    n_ob, n_bo, p = stats.mcnemar_exact(b.loc[common, "violated"].astype(bool), a.loc[common, "violated"].astype(bool))
    d = pd.to_numeric(b.loc[common, "diag_events"], errors="coerce") - pd.to_numeric(a.loc[common, "diag_events"],
                                                                                     errors="coerce")
    d = d.to_numpy(dtype=float)
    d = d[np.isfinite(d)]
    _, pw = stats.wilcoxon(d)
    return f"{n_ob}/{n_bo}, p = {_p(p)}", (f"{_num(float(np.median(d)))}, p = {_p(pw)}" if d.size else "–")


PAIRED_HEADER = ["vs base: left only here / only base, McNemar p", "vs base: median diff. events, Wilcoxon p"]


# --- the tables ---------------------------------------------------------------------------------
def paper_table(p: pd.DataFrame) -> str:
    rows = []
    for cid in PAPER_ROWS:
        g = rows_of(p, cid)
        upd, red, lane = PAPER.get(cid, (None, None, "–"))
        s0 = g[g.seed == 0].iloc[0]
        rows.append([LABEL[cid], "–" if upd is None else f"{upd}", "–" if red is None else f"{red:.1f} %", lane,
                     f"{int(s0['diag_events'])}, {'left' if s0['violated'] else 'kept'}"] + summary_cells(g))
    return table(["row", "paper: updates", "paper: fewer", "paper: lane", "ours seed 0: events, lane"] + SUMMARY_HEADER,
                 rows)


VERSIONS = (("as printed (no guard)", "factors", "as_printed"), ("minimal repair (h_min clamp, today's defaults)",
                                                                  "paper", "et_adp_cbf"),
            ("repaired (`et_adp_repaired`)", "paper", "et_adp_repaired"))


def versions_table(data: dict[str, pd.DataFrame]) -> str:
    """Scenario 2 as printed, minimally repaired and repaired, each paired against the minimal repair."""
    base = rows_of(data["paper"], "et_adp_cbf")
    rob = data["robustness"]
    rows = []
    for label, part, cid in VERSIONS:
        g = rows_of(data[part], cid)
        r = rows_of(rob, cid)
        robust = ", ".join(f"{sid}: {left_rate(rows_of(r, cid, sid))}" for sid in r.scenario.drop_duplicates()) or "not run"
        cmp = ("(base)", "(base)") if cid == "et_adp_cbf" else paired(base, g)
        rows.append([label, f"`{cid}`"] + summary_cells(g) + list(cmp) + [robust])
    return table(["version", "row"] + SUMMARY_HEADER + PAIRED_HEADER + ["robustness suite: left the lane"], rows)


FACTOR_TEXT = {"world_poly": "basis = world_poly", "even_poly": "basis = even_poly", "quadratic": "basis = quadratic (6 terms)"}


def factor_table(data: dict[str, pd.DataFrame]) -> str:
    """Every row of paper-factors (except as_printed) against its base row of paper.toml, paired by seed."""
    f, p = data["factors"], data["paper"]
    rows = []
    for cid in f.controller.drop_duplicates():
        if cid == "as_printed":
            continue
        base_id = "et_adp_cbf" if cid.startswith("cbf[") else "et_adp_repaired"
        g = rows_of(f, cid)
        rows.append([f"`{cid}`", f"`{base_id}`"] + summary_cells(g) + list(paired(rows_of(p, base_id), g)))
    return table(["row", "base"] + SUMMARY_HEADER + PAIRED_HEADER, rows)


def robustness_table(rob: pd.DataFrame) -> str:
    rows = []
    for sid in rob.scenario.drop_duplicates():
        base = rows_of(rob, "et_adp_cbf", sid)
        for cid in ET_ADP_ROBUST:
            g = rows_of(rob, cid, sid)
            cmp = ("(base)", "(base)") if cid == "et_adp_cbf" else paired(base, g)
            rows.append([sid, f"`{cid}`"] + summary_cells(g) + list(cmp))
    return table(["scenario", "row"] + SUMMARY_HEADER + PAIRED_HEADER, rows)


def weight_spread(g: pd.DataFrame) -> float:
    """Median distance of the seeds' final weight vectors W(T) from their mean (0 if every seed converged to one W)."""
    cols = sorted((c for c in g.columns if c.startswith("diag_W[")), key=lambda c: int(c[7:-1]))
    W = g[cols].to_numpy(dtype=float)
    W = W[np.isfinite(W).all(axis=1)]
    return float(np.median(np.linalg.norm(W - W.mean(axis=0), axis=1))) if len(W) else math.nan


def tail_rms(out: Path, part: str, g: pd.DataFrame, seconds: float = 5.0) -> np.ndarray:
    """RMS position error [m] over the last ``seconds`` of each run of g, from its stored trace."""
    vals = []
    for rid in g.run_id:
        tr = load_trace(out / part, rid)
        k = tr["t"] >= tr["t"][-1] - seconds
        e = tr["x"][k, :2] - tr["x_ref"][k, :2]
        vals.append(float(np.sqrt(np.mean(np.sum(e * e, axis=1)))))
    return np.array(vals)


def horizon_rows(out: Path, data: dict[str, pd.DataFrame]) -> list[tuple[str, str, str, pd.DataFrame]]:
    """(horizon label, row id, folder, runs) for the horizon table: the 20 s runs of the same seeds, then 100 s, 200 s."""
    h = data["horizon"]
    seeds = set(h.seed)
    rows = [("20 s", "et_adp_cbf", "paper", rows_of(data["paper"], "et_adp_cbf")),
            ("20 s", "learning_off", "factors", rows_of(data["factors"], "cbf[alpha_1=0.0,alpha_2=0.0]"))]
    rows = [(lab, cid, part, g[g.seed.isin(seeds)]) for lab, cid, part, g in rows]
    for sid in h.scenario.drop_duplicates():
        for cid in h.controller.drop_duplicates():
            rows.append((sid.split("_")[-1].replace("s", " s"), cid, "horizon", rows_of(h, cid, sid)))
    return rows


def horizon_table(out: Path, data: dict[str, pd.DataFrame]) -> tuple[str, dict]:
    rows, facts, base = [], {}, {}
    for lab, cid, part, g in horizon_rows(out, data):
        base.setdefault(lab, g)
        cmp = paired(base[lab], g) if base[lab] is not g else ("(base)", "(base)")
        rms_tail = tail_rms(out, part, g)
        drift, change = values(g, "diag_weight_drift_5s"), values(g, "diag_weight_change")
        facts[(lab, cid)] = dict(rms_tail=float(np.median(rms_tail)), settled=int((rms_tail < 0.01).sum()), drift=float(np.median(drift)),
                                 change=float(np.median(change)), left=left(g), n=len(g),
                                 spread=weight_spread(g), first=median(g[g.violated.astype(bool)], "first_violation"))
        rows.append([lab, f"`{cid}`", f"{len(g)}", left_rate(g), _num(facts[(lab, cid)]["first"]),
                     med_iqr(g, "diag_events"), _num(float(np.median(change))), _num(float(np.median(drift))),
                     _num(facts[(lab, cid)]["spread"]), _num(float(np.median(rms_tail))), med_iqr(g, "final_pos")]
                    + list(cmp))
    return table(["horizon", "row", "seeds", "left the lane (Wilson 95 %)", "first exit [s]: median",
                  "events: median [IQR]", "abs(W(T) - W(0)): median", "abs(W(T) - W(T - 5 s)): median",
                  "spread of W(T) across seeds", "RMS pos. last 5 s [m]: median", "final pos. error [m]: median [IQR]"] + PAIRED_HEADER,
                 rows), facts


ABLATION_TEXT = {
    "default": "defaults (= paper row et_adp_cbf)",
    "cbf_off": "cbf = false (= paper row et_adp)",
    "basis_world_poly": "basis = world_poly",
    "probing_input": "probing = input",
    "probing_none": "probing = none",
    "probing_uniform01": "probing_dist = uniform (U[0, 1])",
    "feedforward_continuous": "hold_feedforward = false",
    "weights_live": "hold_weights = false",
    "threshold_G_event": "threshold_G = event (G(z_es))",
    "lane_geometric": "lane_mode = geometric",
    "guard_none": "barrier_guard = none",
    "guard_h_min_0.001": "h_min = 0.001 m",
    "learning_off": "alpha_1 = alpha_2 = 0 (learning off)",
    "cbf_off_feedforward_continuous": "cbf = false, hold_feedforward = false",
    "cbf_off_learning_off": "cbf = false, learning off",
    "alpha_2_perturbed": "alpha_2 * (1 + 1e-12) (sensitivity check)",
}


def ablation_table(a: pd.DataFrame) -> str:
    rows = []
    for cid in a.controller.drop_duplicates():
        g = rows_of(a, cid)
        rows.append([f"`{cid}`", ABLATION_TEXT.get(cid, ""), med_iqr(g, "diag_events"), med_iqr(g, "updates"),
                     f"{left(g)}/{len(g)}", med_iqr(g, "time_outside"), med_iqr(g, "rms_pos"),
                     med_iqr(g, "diag_weight_norm"), f"{int((g.status == 'diverged').sum())}"])
    return table(["row", "change from defaults", "feedback events", "actuator updates", "left lane",
                  "time outside [s]", "RMS pos. [m]", "abs(W) final", "diverged"], rows)


# --- prose with numbers read from the runs ------------------------------------------------------
def barrier_facts() -> dict[str, float]:
    """The printed B_bound (r_hw = 0.2 m, k_p = 3.5, c = 1): slope at the edge and mid-lane, and the h < 0
    where its slope changes sign (beyond it the gradient pushes outwards)."""
    cfg = controllers.get("et_adp").Config()
    d = lambda h: cost.bounded_barrier(h, 0.2, cfg.k_p, cfg.c)[2]  # noqa: E731
    return {"edge": d(0.0), "mid": d(0.1), "reversal_mm": 1e3 * brentq(d, -0.1, -1e-6)}


def initial_barrier() -> tuple[float, float]:
    """h_cbf (paper mode) and B = k_p s / h at the paper's x0, as the controller evaluates them."""
    from lanebench.controllers.base import Problem
    scenario = Scenario.from_spec(load_suite("paper").scenarios[0][1])
    ctrl = controllers.make("et_adp")
    ctrl.reset(Problem.from_scenario(scenario), seed=0)
    h = ctrl._observe(0.0, tuple(scenario.x0))[12]
    return h, ctrl.config.k_p * cost.schedule(h, scenario.lane_half_width)[0] / h


def where(g: pd.DataFrame, value: float) -> str:
    col = values(g, "diag_events")
    if value > col.max():
        return f"above all {len(col)} of our seeds (max {col.max():.0f})"
    if value < col.min():
        return f"below all {len(col)} of our seeds (min {col.min():.0f})"
    return f"inside the range of our {len(col)} seeds ({(col < value).sum()} below it)"


def drift_ms(q: float = 50) -> float:
    """Time [ms] for the feedforward u_ss(t) alone to drift by gamma from u_ss(t_k): percentile q over a period."""
    scenario = Scenario.from_spec(load_suite("paper").scenarios[0][1])
    gamma = controllers.get("et_adp").Config().gamma
    t = np.arange(0.0, scenario.reference.period, scenario.dt)
    rate = np.linalg.norm(np.gradient(scenario.reference.feedforwards(t), scenario.dt, axis=0), axis=1)
    return float(np.percentile(1e3 * gamma / rate, q))


def kept_range(g: pd.DataFrame) -> str:
    k = g[~g.violated.astype(bool)]
    x = values(k, "diag_events")
    return f"{x.min():.0f}–{x.max():.0f} (median {np.median(x):.0f}, {len(x)} seeds)" if x.size else "– (no seed kept the lane)"


def findings(data: dict[str, pd.DataFrame], hfacts: dict) -> str:
    p, f = data["paper"], data["factors"]
    s1, s2, rep = rows_of(p, "et_adp"), rows_of(p, "et_adp_cbf"), rows_of(p, "et_adp_repaired")
    n = len(s2)
    bf = barrier_facts()
    h0, B0 = initial_barrier()
    pr = rows_of(f, "as_printed")
    lo = rows_of(f, "cbf[alpha_1=0.0,alpha_2=0.0]")
    basis = {b: rows_of(f, f"cbf[basis={b}]") for b in ("world_poly", "even_poly", "quadratic")}
    gam = {g: rows_of(f, f"cbf[gamma={g}]") for g in (0.00025, 0.0005, 0.002, 0.004)}
    periodic = 20000
    rep_share = 100 * median(rep, "diag_events") / periodic
    rob = data["robustness"]
    rob_rep = rows_of(rob, "et_adp_repaired")
    rob_rate = 100 * left(rob_rep) / len(rob_rep) if len(rob_rep) else math.nan
    hz = {k: v for k, v in hfacts.items()}
    h200 = [k for k in hz if k[0] == "200 s"]
    text = f"""\
**Update counts.** The paper reports 3826 (scenario 1) and 7763 (scenario 2) updates. Over {n} seeds we
measure a median of {median(s1, 'diag_events'):.0f} and {median(s2, 'diag_events'):.0f} feedback events (IQR and the
bootstrap interval of the median in the table). The paper's 3826 lies {where(s1, 3826)}, its 7763
{where(s2, 7763)} -- statements that hold for these {n} seeds only. Most events come from the zero-order
hold of the feedforward: with gamma = 0.001 the held u_ss(t_k) alone drifts out of the trigger floor after
{drift_ms():.1f} ms (median over a period). So gamma largely sets the count: in the seeds that keep the
lane, gamma/4 gives {kept_range(gam[0.00025])}, gamma/2 {kept_range(gam[0.0005])}, gamma
{kept_range(s2)}, 2 gamma {kept_range(gam[0.002])} and 4 gamma {kept_range(gam[0.004])} events.

**Lane keeping with the printed barrier.** Without the CBF the robot leaves the lane in {left(s1)}/{n}
seeds (the paper: left, Fig. 2a). With the CBF (minimal repair: h_min clamp) it leaves it in {left(s2)}/{n}
seeds, against "remains within the lane whenever the initial condition lies inside the safe set". The
critic basis is a factor of the same size as the barrier: with the same barrier the lane is left in
{left(basis['world_poly'])}/{n} (world_poly), {left(basis['even_poly'])}/{n} (even_poly) and
{left(basis['quadratic'])}/{n} (quadratic) seeds against {left(s2)}/{n} for frame_poly (McNemar tests in the
factor table). Two properties of the printed barrier explain why it cannot guarantee the lane: (i) h_cbf
depends on the position only, so G'(z) grad B_bound has no w component: the barrier can brake or speed up the
robot, never turn it; (ii) dB_bound/dh is {bf['edge']:.1f} at the lane edge (h = 0) against {bf['mid']:.1f}
at mid-lane -- weakest where it is needed -- and changes sign {abs(bf['reversal_mm']):.1f} mm outside the lane
(h = {bf['reversal_mm'] / 1e3:.4f} m): beyond, the barrier term of the policy pushes the robot further out.
*As printed* (no guard), the paper's x0 sits on the paper-mode boundary: h_cbf(x0) = {h0:.2g} m, B = {B0:.2g}
enters the first Bellman residual, the weights jump and eq. 36's threshold becomes so large that few events
fire (median {median(pr, 'diag_events'):.0f}); the lane is left in {left(pr)}/{len(pr)} seeds.

**The repaired barrier.** `et_adp_repaired` puts cbf_qp's look-ahead offset inside B and B_bound
(h = r_hw - l - abs(d(p + l (cos th, sin th))), l = 0.05 m, geometric closest point: both inputs appear and
h >= 0 implies the robot is in the lane) and holds s = 1 outside the lane, with the tangent line of
1/(h + c), so B_bound keeps decreasing in h at any distance outside. It leaves the lane in {left(rep)}/{n}
seeds of the paper scenario (target: at most 5 %) with a median of {median(rep, 'diag_events'):.0f} events,
{rep_share:.0f} % of the {periodic} periodic updates (target: at most 40 %), and in
{left(rob_rep)}/{len(rob_rep)} ({rob_rate:.0f} %) of the robustness draws (target: at most 10 %; `et_adp_cbf`:
{left(rows_of(rob, 'et_adp_cbf'))}/{len(rows_of(rob, 'et_adp_cbf'))}). In the robustness suite, with its measurement
noise, eq. 36 fires at {100 * median(rob_rep, 'diag_events') / periodic:.0f} % of the steps (median;
`et_adp_cbf`: {100 * median(rows_of(rob, 'et_adp_cbf'), 'diag_events') / periodic:.0f} %): the update target is
met only without noise. Its median RMS position error is {median(rep, 'rms_pos'):.2f} m against
{median(s2, 'rms_pos'):.2f} m for `et_adp_cbf` (paper scenario) and {median(rob_rep, 'rms_pos'):.2f} m in the
robustness draws. With the even basis (`repaired[basis=even_poly]`, factor table; a combination looked at
after the row was fixed, not run on the robustness suite) the lane is left in
{left(rows_of(f, 'repaired[basis=even_poly]'))}/{len(rows_of(f, 'repaired[basis=even_poly]'))} seeds.

**Does the critic learn?** With learning off (alpha_1 = alpha_2 = 0) the 20 s runs leave the lane in
{left(lo)}/{len(lo)} seeds against {left(s2)}/{n} (McNemar in the factor table) with a median of
{median(lo, 'diag_events'):.0f} events against {median(s2, 'diag_events'):.0f}: over 20 s the closed loop is set by the
random initial weights and the analytic barrier term."""
    if h200:
        on, off, on20 = hz[("200 s", "et_adp_cbf")], hz[("200 s", "learning_off")], hz[("20 s", "et_adp_cbf")]
        random_spread = math.sqrt(23 / 12)  # E|W - mean| for independent U[0, 1]^23 draws, about sqrt(l_N / 12)
        settle = ("the weights settle where the seed puts them instead of converging to one set of optimal weights"
                  if on["spread"] > 0.5 * random_spread else "consistent with convergence to one set of weights")
        ratio = on["rms_tail"] / off["rms_tail"]
        tail = ("within 25 % of each other: learning does not make the difference" if 0.8 <= ratio <= 1.25
                else "smaller with learning" if ratio < 1 else "larger with learning")
        text += f""" Over 200 s ({on['n']} seeds, paired with the 20 s runs of the same seeds) the weights move by a
median of {on['change']:.3g} in all (abs(W(T) - W(0)); a U[0, 1] start has norm about {math.sqrt(23 / 3):.1f}) and by
{on['drift']:.2g} over the last 5 s (20 s runs: {on20['drift']:.2g}): they stop moving soon after the probing ends
at 10 s. The final weights of different seeds lie a median {on['spread']:.3g} from their mean ({on20['spread']:.3g} at
20 s; independent U[0, 1] draws: about {random_spread:.2f}): {settle}. The lane is left in {on['left']}/{on['n']}
seeds with learning and {off['left']}/{off['n']} without, at a median first exit of {on20['first']:.2g} s (20 s
runs): the exits happen in the initial transient, which a longer horizon cannot undo. Fig. 3's tracking error
"converging toward zero": the median RMS position error over the last 5 s is {on['rms_tail']:.2g} m at 200 s
with learning and {off['rms_tail']:.2g} m without ({tail}; 20 s: {on20['rms_tail']:.2g} m); it is below 1 cm in
{on['settled']}/{on['n']} seeds with learning and {off['settled']}/{off['n']} without: the error converges in those
seeds whether or not the critic learns."""
    return text


def sensitivity(a: pd.DataFrame) -> str:
    """Per seed: default vs alpha_2 perturbed in the 12th digit."""
    d = rows_of(a, "default").set_index("seed")
    g = rows_of(a, "alpha_2_perturbed").set_index("seed").reindex(d.index)
    kept = ~d["violated"].astype(bool)
    changed = d["diag_events"] != g["diag_events"]
    flips = int((d["violated"].astype(bool) != g["violated"].astype(bool)).sum())
    rel = (g["diag_events"] / d["diag_events"] - 1).abs()
    n_kept, n_left = int((changed & kept).sum()), int((changed & ~kept).sum())
    fmt = lambda v: "–" if pd.isna(v) else f"{100 * v:.3g} %"  # noqa: E731
    return (f"**Sensitivity to rounding.** Changing alpha_2 in the 12th digit (`alpha_2_perturbed`, 10 seeds) changes "
            f"the event count in {int(changed.sum())}/{len(d)} seeds: in {n_kept} of the {int(kept.sum())} seeds that "
            f"keep the lane and in {n_left} of the {int((~kept).sum())} that leave it (largest relative change "
            f"{fmt(rel[kept].max())} among the former, {fmt(rel[~kept].max())} among the latter); the lane verdict "
            f"flips in {flips} seeds. Robust summaries: lane verdicts, rates with their intervals, and medians of "
            f"the counts over many seeds; not robust: the event count (and time outside) of any single run that "
            f"leaves the lane, and so the extremes (min, max) of a row.")


# --- the document -------------------------------------------------------------------------------
FALSIFY = ["robustness", "--controllers", *ET_ADP_ROBUST, "--budget", "40"]  # CMA-ES, seed 0, both references


def run_all(out: Path, jobs: int | None, fresh: bool) -> None:
    for part in PLAN:
        run_suite(part.load(), out / part.folder, jobs=jobs, only=part.only, fresh=fresh)
    # the falsifier (compare/falsify.py) over the robustness box; stored evaluations are reused
    if lanebench(["falsify", *FALSIFY, "--out", str(out / "falsify")] + (["--jobs", str(jobs)] if jobs else [])):
        raise SystemExit("lanebench falsify failed")


def falsify_table(out: Path) -> str:
    """The falsifier's best margin per (reference, controller), read from DIR/falsify/falsify.json."""
    info = json.loads((out / "falsify" / "falsify.json").read_text())
    rows = [[e["scenario"], f"`{e['controller']}`", e["method"], f"{e['evaluations']}", f"{e['best_margin']:.3g}",
             "yes" if e["violated"] else "no", f"{e['evals_to_violation']}" if e["evals_to_violation"] else "–",
             f"`{e['worst_case_suite']}`"] for e in info["results"]]
    return (f"Command: `{info['command']}`. Objective: the run's min_margin over the robustness box (offset,\n"
            "heading, noise and disturbance scales), minimised; negative = the lane is left.\n\n"
            + table(["reference", "row", "method", "runs", "best margin [m]", "violated", "runs to 1st violation",
                     "worst case (suite, in the falsify folder)"], rows))


def figures(out: Path, doc: Path, data: dict[str, pd.DataFrame]) -> str:
    fig_dir = doc.parent / "figures" / "reproduction"
    if fig_dir.exists():
        shutil.rmtree(fig_dir)
    p = data["paper"]
    runs = {cid: rows_of(p, cid).set_index("seed").loc[0, "run_id"] for cid in ("et_adp", "et_adp_cbf", "et_adp_repaired")}
    for cid, rid in runs.items():
        if lanebench(["plot", str(out / "paper"), "--run", rid, "--dest", str(fig_dir / cid)]):
            raise SystemExit(f"lanebench plot failed for {cid} ({rid})")
    rel = lambda path: os.path.relpath(path, doc.parent)  # noqa: E731
    md = [f"Runs (seed 0, in `{out / 'paper'}`): " + ", ".join(f"{cid} `{rid}`" for cid, rid in runs.items()) + ".\n"]
    for name, title in (("trajectory", "Fig. 2: trajectory in the lane"), ("states", "Fig. 3: states vs reference"),
                        ("events", "Fig. 4: cumulative updates and inter-event intervals")):
        md.append(f"**{title}** -- (a) cbf = false, (b) cbf = true, (c) repaired; seed 0.\n")
        md.append(" ".join(f"![{cid} {name}]({rel(fig_dir / cid / (name + '.png'))})" for cid in runs) + "\n")
    return "\n".join(md)


def document(out: Path, doc: Path, data: dict[str, pd.DataFrame], elapsed: float) -> str:
    htable, hfacts = horizon_table(out, data)
    now = datetime.now(timezone.utc)
    return f"""# Reproduction: event-triggered ADP with the lane-keeping CBF

Generated by `python bench/reproduce.py` on {now:%Y-%m-%d %H:%M} UTC ({platform.machine()}, {os.cpu_count()} cores,
Python {platform.python_version()}; this invocation: {elapsed:.0f} s including the runs it had to do). Do not edit by
hand: rerun the command. Raw runs: `{out}/<part>` for the parts {', '.join(f'`{p.folder}`' for p in PLAN)}
(result contract of the README; `lanebench table DIR` prints them).

Setting: the paper's Sec. V and Table I (ellipse r1 = 1.3 m, r2 = 1 m, omega = 0.8 rad/s, r_hw = 0.2 m,
x0 = (1.1, 0.2, 0), 20 s at dt = 1 ms, alpha_1 = 0.004, alpha_2 = 0.08, alpha = 5, gamma = 0.001,
ubar = (5, 5), Q = I, R = I, l_N = 23, k_p = {cost.K_P:g}, c = {cost.C:g}, weights U[0, 1] from the run's seed, probing for
10 s). Choices the paper leaves open are the defaults of `et_adp` (see its docstring and the README).
"Events" are eq. 36 firings (the `events` diagnostic; equal to the actuator updates for these rows).
Seeds 0-{SEEDS - 1} unless a table says otherwise; every row of a table runs the same seeds, so rows are
compared pairwise per seed: an exact McNemar test (scipy's binomial test on the discordant pairs) for the
lane verdicts and a Wilcoxon signed-rank test for the event counts. Medians carry a seeded
percentile-bootstrap 95 % interval (2000 resamples), rates a Wilson 95 % interval. Lane safety is judged on
the geometric lane for every row.

## The paper's numbers beside ours ({SEEDS} seeds)

{paper_table(data['paper'])}
{findings(data, hfacts)}

## As printed, minimally repaired, repaired (scenario 2, {SEEDS} seeds; robustness: 100 draws per reference)

Paired tests against the minimal repair (`et_adp_cbf`).

{versions_table(data)}
## Factors ({SEEDS} seeds each, paired with their base row)

`cbf[...]` rows change one field of `et_adp_cbf`, `repaired[...]` rows one field of `et_adp_repaired`
(suite `paper-factors`; row ids from its controller-parameter sweeps). gamma from gamma/4 to 4 gamma,
alpha_1 and alpha_2 at /4 and x4, both zero = learning off.

{factor_table(data)}
## Robustness suite (100 random draws per reference, paired)

{robustness_table(data['robustness'])}
## Horizon: does the critic learn?

Suite `paper-horizon` (100 s and 200 s, seeds 0-{int(data['horizon'].seed.max())}) beside the 20 s runs of the same
seeds; learning_off is paired with et_adp_cbf of the same horizon. "Spread of W(T)" is the median distance of the seeds' final weights from their mean: it would shrink
towards 0 if every seed converged to the same weights.

{htable}
## Falsifier

{falsify_table(out)}
## Ablations (one choice at a time around the defaults, 10 seeds each)

{ablation_table(data['ablations'])}
{sensitivity(data['ablations'])}

## Figures 2-4 (seed 0), drawn by `lanebench plot DIR --run ID`

{figures(out, doc, data)}"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("lanebench-results/reproduction"))
    ap.add_argument("--doc", type=Path, default=Path("docs/reproduction.md"))
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--fresh", action="store_true", help="rerun every run instead of resuming (after a code change)")
    args = ap.parse_args()
    start = time.perf_counter()
    run_all(args.out, args.jobs, args.fresh)
    data = {part.folder: load_part(args.out, part) for part in PLAN}
    text = document(args.out, args.doc, data, time.perf_counter() - start)
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text(text)
    print(f"wrote {args.doc} in {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
