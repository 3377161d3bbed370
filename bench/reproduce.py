"""Regenerate docs/reproduction.md: the paper's claims (Sec. V) beside what et_adp measures here.

Run from the repository root:

    python bench/reproduce.py [--out lanebench-results/reproduction] [--jobs N] [--doc docs/reproduction.md] [--fresh]

It runs (resuming finished runs in --out) the paper suite's et_adp rows over 10 seeds and the
paper-ablations suite (10 seeds), draws Figs. 2-4 for seed 0 of both paper rows with
`lanebench plot DIR --run ID`, and writes the Markdown report with its tables. Run ids hash the
configuration, not the code: pass --fresh after changing the controller. Nothing in the
report is typed by hand except the fixed prose; every number comes from the stored runs.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import shutil
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pandas as pd

from lanebench import controllers

from lanebench.compare.cli import main as lanebench
from lanebench.compare.runner import run_suite
from lanebench.compare.store import read_runs
from lanebench.compare.suite import load_suite
from lanebench.plants import Scenario, cost

SEEDS = 10
PAPER_ROWS = ("et_adp", "et_adp_cbf", "adp_periodic")
PAPER = {  # Sec. V of the paper: updates of 20,000 periodic samples, and the lane outcome (Fig. 2)
    "et_adp": (3826, 80.9, "left the lane"),
    "et_adp_cbf": (7763, 61.2, "kept the lane"),
    "adp_periodic": (20000, 0.0, "(not shown)"),
}
LABEL = {"et_adp": "scenario 1: actuator limits only (cbf = false)",
         "et_adp_cbf": "scenario 2: actuator limits + CBF (cbf = true)",
         "adp_periodic": "continuous feedback (every step, cbf = true)"}


def frame(records: list[dict]) -> pd.DataFrame:
    """One row per run: controller id, seed, status, metrics and diagnostics."""
    rows = []
    for r in records:
        row = {"controller": r["controller_id"], "seed": r["seed"], "status": r["status"], "run_id": r["run_id"]}
        for key, value in {**r.get("metrics", {}), **{f"diag_{k}": v for k, v in r.get("diagnostics", {}).items()}}.items():
            row[key] = float(value) if isinstance(value, str) and value in ("inf", "-inf", "nan") else value
        rows.append(row)
    return pd.DataFrame(rows)


def _num(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if abs(v) >= 100:
        return f"{v:.0f}"
    return f"{v:.3g}"


def med_range(col: pd.Series) -> str:
    col = pd.to_numeric(col, errors="coerce").dropna()
    if col.empty:
        return "–"
    return f"{_num(col.median())} [{_num(col.min())}–{_num(col.max())}]"


def count(col: pd.Series) -> str:
    return f"{int(col.astype(bool).sum())}/{len(col)}"


def table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows]) + "\n"


def paper_table(df: pd.DataFrame) -> str:
    rows = []
    for cid in PAPER_ROWS:
        g = df[df.controller == cid]
        upd, red, lane = PAPER[cid]
        s0 = g[g.seed == 0].iloc[0]
        rows.append([LABEL[cid], f"{upd}", f"{red:.1f} %", lane,
                     med_range(g["diag_events"]), med_range(g["reduction_pct"]) + " %",
                     f"{int(s0['diag_events'])}, {'left' if s0['violated'] else 'kept'}",
                     f"left in {count(g['violated'])}", med_range(g["time_outside"]), med_range(g["max_excursion"]),
                     med_range(g["rms_pos"]), f"{int((g.status != 'ok').sum())}"])
    return table(["row", "paper: updates", "paper: fewer", "paper: lane", "ours: updates", "ours: fewer",
                  "ours seed 0: updates, lane", "ours: lane", "time outside [s]", "max excursion [m]",
                  "RMS pos. error [m]", "not ok"], rows)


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


def ablation_table(df: pd.DataFrame) -> str:
    rows = []
    for cid in df.controller.drop_duplicates():
        g = df[df.controller == cid]
        rows.append([f"`{cid}`", ABLATION_TEXT.get(cid, ""), med_range(g["diag_events"]), med_range(g["updates"]),
                     f"{count(g['violated'])}", med_range(g["time_outside"]), med_range(g["max_excursion"]),
                     med_range(g["rms_pos"]), med_range(g["final_pos"]), med_range(g["diag_weight_norm"]),
                     f"{int((g.status == 'diverged').sum())}"])
    return table(["row", "change from defaults", "feedback events", "actuator updates", "left lane",
                  "time outside [s]", "max excursion [m]", "RMS pos. [m]", "final pos. [m]", "|W| final",
                  "diverged"], rows)


def median(df: pd.DataFrame, cid: str, col: str) -> float:
    return float(pd.to_numeric(df[df.controller == cid][col], errors="coerce").median())


def left(df: pd.DataFrame, cid: str) -> int:
    return int(df[df.controller == cid]["violated"].astype(bool).sum())


def findings(p: pd.DataFrame, a: pd.DataFrame) -> str:
    """The comparison in words, every number read from the runs."""
    e1, e2 = median(p, "et_adp", "diag_events"), median(p, "et_adp_cbf", "diag_events")
    l1, l2 = left(p, "et_adp"), left(p, "et_adp_cbf")
    s0 = p[p.seed == 0].set_index("controller")
    ff, ff1 = median(a, "feedforward_continuous", "diag_events"), median(a, "cbf_off_feedforward_continuous", "diag_events")
    lo, lo1 = median(a, "learning_off", "diag_events"), median(a, "cbf_off_learning_off", "diag_events")
    geo_left, geo_rms = left(a, "lane_geometric"), median(a, "lane_geometric", "rms_pos")
    h0, B0 = initial_barrier()
    return f"""\
**Update counts.** The paper reports 3826 (scenario 1) and 7763 (scenario 2) updates. We measure a
median of {e1:.0f} and {e2:.0f} over {SEEDS} seeds (seed 0: {s0.loc['et_adp', 'diag_events']:.0f} and
{s0.loc['et_adp_cbf', 'diag_events']:.0f}), with a wide spread across seeds (table above). The direction of
the paper's claim (fewer updates without the CBF than with it) {'holds' if e1 < e2 else 'does not hold'} in
our medians, but both medians are well below the paper's counts; the paper's 3826 lies
{where(p, 'et_adp', 3826)} and its 7763 {where(p, 'et_adp_cbf', 7763)}. Two ablations explain
where the events come from. (i) *Zero-order hold of the feedforward*: with the defaults the held input keeps
u_ss(t_k) (eq. 32), so ||e_u|| grows by the drift of u_ss alone, which reaches gamma = 0.001 after
{drift_ms():.1f} ms (median over one period of the ellipse; at least {drift_ms(0):.1f} ms);
applying the feedforward continuously (`feedforward_continuous`) cuts the feedback events from
{median(a, 'default', 'diag_events'):.0f} to {ff:.0f} (cbf on) and from {median(a, 'cbf_off', 'diag_events'):.0f}
to {ff1:.0f} (cbf off) -- most events of the default rows are caused by the feedforward drift, not by the
state. (ii) *Learning*: with alpha_1 = alpha_2 = 0 the counts are {lo:.0f} (cbf on) and {lo1:.0f} (cbf off),
close to the learning rows ({median(a, 'default', 'diag_events'):.0f} and {median(a, 'cbf_off', 'diag_events'):.0f}),
and so are the lane outcomes (left in {left(a, 'learning_off')}/{SEEDS} and {left(a, 'cbf_off_learning_off')}/{SEEDS} seeds
against {left(a, 'default')}/{SEEDS} and {left(a, 'cbf_off')}/{SEEDS}). The critic does move (median |W| from
{median(a, 'learning_off', 'diag_weight_norm'):.2f} at the U[0, 1] start to {median(a, 'default', 'diag_weight_norm'):.2f}
at 20 s, all of it before the last 5 s: median drift over the last 5 s
{median(a, 'default', 'diag_weight_drift_5s'):.2g}), but over 20 s the closed loop is set by the random initial
weights and the analytic barrier term rather than by what the critic learns.
The seed is therefore the dominant factor in the count, which a single-seed paper figure cannot show.

**Lane keeping.** Without the CBF the robot leaves the lane in {l1}/{SEEDS} seeds (the paper: left, Fig. 2a)
-- this agrees. With the CBF it leaves the lane in {l2}/{SEEDS} seeds; seed 0 {'keeps' if not s0.loc['et_adp_cbf', 'violated'] else 'leaves'}
it, as the paper's Fig. 2b shows for its one run (the continuous-feedback row `adp_periodic` leaves it in
{left(p, 'adp_periodic')}/{SEEDS} seeds, seed 0 {'included' if s0.loc['adp_periodic', 'violated'] else 'not included'}), but the claim "remains within the lane whenever the initial
condition lies inside the safe set" does not hold across seeds here. The reason is structural and visible in
the ablations: in either offset mode h_cbf depends on the position only, so G'(z) grad B_bound has a v component and no w component (relative degree 2 in w): the barrier can
slow the robot down or speed it up, never turn it. `lane_geometric` (closest path point) keeps the lane in
{SEEDS - geo_left}/{SEEDS} seeds, but only by letting the robot fall behind along the path (median RMS position error
{geo_rms:.2f} m against {median(a, 'default', 'rms_pos'):.2f} m): in geometric mode being behind the reference
costs no barrier. `guard_none` shows why a guard is needed at all: the paper's own x0 has h_cbf = 0 in paper
mode (|e_lat| = r_hw at t = 0: h_cbf(x0) = {h0:.2g} m in floating point), B = {B0:.2g} enters the first Bellman residual and the weights jump by orders of
magnitude (median |W| {median(a, 'guard_none', 'diag_weight_norm'):.3g}), after which the threshold of eq. 36 is so large
that almost no further event fires ({median(a, 'guard_none', 'diag_events'):.0f} events).

**The other choices.** Median feedback events and lane outcome relative to the defaults
({median(a, 'default', 'diag_events'):.0f} events, left in {left(a, 'default')}/{SEEDS}):
{others(a)}. Probing through the input multiplies the events, since each probe is itself an input jump
that eq. 36 catches at the next step. Rows with `hold_feedforward` or `hold_weights` false send a new
actuator command every step (actuator updates = 20,000) although feedback events stay few. With few
events the inter-event integrals are long, the residuals large and the jumps of eq. 34 feed back on
themselves: in the rows marked `diverged` the critic weights grow until the residual overflows (last
delta = inf), and the guards end the run at the first non-finite value, see the `diverged` column)."""


def initial_barrier() -> tuple[float, float]:
    """h_cbf (paper mode) and B = k_p s / h at the paper's x0, as the controller evaluates them."""
    from lanebench.controllers.base import Problem
    scenario = Scenario.from_spec(load_suite("paper").scenarios[0][1])
    ctrl = controllers.make("et_adp")
    ctrl.reset(Problem.from_scenario(scenario), seed=0)
    h = ctrl._observe(0.0, tuple(scenario.x0))[12]
    return h, ctrl.config.k_p * cost.schedule(h, scenario.lane_half_width)[0] / h


def where(p: pd.DataFrame, cid: str, value: float) -> str:
    col = pd.to_numeric(p[p.controller == cid]["diag_events"], errors="coerce")
    if value > col.max():
        return f"above all {len(col)} of our seeds (max {col.max():.0f})"
    if value < col.min():
        return f"below all {len(col)} of our seeds (min {col.min():.0f})"
    return f"inside our seed range ({(col < value).sum()} of {len(col)} seeds below it)"


def drift_ms(q: float = 50) -> float:
    """Time [ms] for the feedforward u_ss(t) alone to drift by gamma from u_ss(t_k): percentile q over a period."""
    suite = load_suite("paper")
    scenario = Scenario.from_spec(suite.scenarios[0][1])
    gamma = controllers.get("et_adp").Config().gamma
    t = np.arange(0.0, scenario.reference.period, scenario.dt)
    rate = np.linalg.norm(np.gradient(scenario.reference.feedforwards(t), scenario.dt, axis=0), axis=1)
    return float(np.percentile(1e3 * gamma / rate, q))


def sensitivity(a: pd.DataFrame) -> str:
    """Per seed: default vs alpha_2 perturbed in the 12th digit."""
    d = a[a.controller == "default"].set_index("seed")
    g = a[a.controller == "alpha_2_perturbed"].set_index("seed").reindex(d.index)
    kept = ~d["violated"].astype(bool)
    changed = d["diag_events"] != g["diag_events"]
    flips = int((d["violated"].astype(bool) != g["violated"].astype(bool)).sum())
    rel = (g["diag_events"] / d["diag_events"] - 1).abs()
    n_kept, n_left = int((changed & kept).sum()), int((changed & ~kept).sum())
    if n_left and not n_kept and not flips:
        verdict = ("Runs that leave the lane are chaotic: their event counts (and so the seed ranges above) "
                   "are not reproducible beyond the rounding of the arithmetic, while the lane verdicts and the "
                   "runs that stay in the lane are stable. Medians and lane counts are the robust summary.")
    elif not changed.any():
        verdict = "No seed moved: the per-seed numbers above are stable at this level."
    else:
        verdict = ("Event counts and outcomes move under perturbations of rounding size; read the seed ranges "
                   "as spreads, not as reproducible per-seed values.")
    fmt = lambda v: "–" if pd.isna(v) else f"{100 * v:.3g} %"  # noqa: E731
    return (f"**Sensitivity to rounding.** Changing alpha_2 in the 12th digit (`alpha_2_perturbed`) changes the "
            f"event count in {int(changed.sum())}/{len(d)} seeds: in {n_kept} of the {int(kept.sum())} seeds that "
            f"keep the lane and in {n_left} of the {int((~kept).sum())} that leave it (largest relative change "
            f"{fmt(rel[kept].max())} among the former, {fmt(rel[~kept].max())} among the latter); the lane "
            f"verdict flips in {flips} seeds. {verdict}")


def others(a: pd.DataFrame) -> str:
    base = median(a, "default", "diag_events")
    parts = []
    for cid in ("basis_world_poly", "probing_none", "probing_uniform01", "probing_input", "threshold_G_event",
                "guard_h_min_0.001", "weights_live"):
        e = median(a, cid, "diag_events")
        parts.append(f"`{cid}` {e:.0f} events ({100 * (e / base - 1):+.0f} %), left in {left(a, cid)}/{SEEDS}")
    return "; ".join(parts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("lanebench-results/reproduction"))
    ap.add_argument("--doc", type=Path, default=Path("docs/reproduction.md"))
    ap.add_argument("--jobs", type=int, default=None)
    ap.add_argument("--fresh", action="store_true", help="rerun every run instead of resuming (after a code change)")
    args = ap.parse_args()
    paper_dir, abl_dir = args.out / "paper", args.out / "ablations"
    run_suite(load_suite("paper", seeds=SEEDS), paper_dir, jobs=args.jobs, only=PAPER_ROWS, fresh=args.fresh)
    run_suite(load_suite("paper-ablations"), abl_dir, jobs=args.jobs, fresh=args.fresh)
    ids = {r.controller_id: r.run_id for r in load_suite("paper", seeds=SEEDS).runs()
           if r.controller_id in PAPER_ROWS and r.seed == 0}
    p = frame([r for r in read_runs(paper_dir) if r["run_id"] in
               {s.run_id for s in load_suite("paper", seeds=SEEDS).runs() if s.controller_id in PAPER_ROWS}])
    abl_ids = {s.run_id for s in load_suite("paper-ablations").runs()}
    a = frame([r for r in read_runs(abl_dir) if r["run_id"] in abl_ids])
    order = [cid for cid, _ in load_suite("paper-ablations").controllers]
    a["controller"] = pd.Categorical(a["controller"], order)
    a = a.sort_values(["controller", "seed"])
    a["controller"] = a["controller"].astype(str)

    fig_dir = args.doc.parent / "figures" / "reproduction"
    if fig_dir.exists():
        shutil.rmtree(fig_dir)
    figures = []
    for cid in ("et_adp", "et_adp_cbf"):
        dest = fig_dir / cid
        code = lanebench(["plot", str(paper_dir), "--run", ids[cid], "--dest", str(dest)])
        if code:
            raise SystemExit(f"lanebench plot failed for {cid} ({ids[cid]})")
        figures.append((cid, dest))

    rel = lambda path: os.path.relpath(path, args.doc.parent)  # noqa: E731
    fig_md = []
    for name, title in (("trajectory", "Fig. 2: trajectory in the lane"), ("states", "Fig. 3: states vs reference"),
                        ("events", "Fig. 4: cumulative updates and inter-event intervals")):
        fig_md.append(f"**{title}** -- (a) cbf = false, (b) cbf = true, seed 0.\n")
        fig_md.append(" ".join(f"![{cid} {name}]({rel(dest / (name + '.png'))})" for cid, dest in figures) + "\n")

    now = datetime.now(timezone.utc)
    doc = f"""# Reproduction: event-triggered ADP with the lane-keeping CBF

Generated by `python bench/reproduce.py` on {now:%Y-%m-%d %H:%M} UTC ({platform.machine()}, {os.cpu_count()} cores,
Python {platform.python_version()}). Do not edit by hand: rerun the command. Raw runs: `{paper_dir}` and
`{abl_dir}` (result contract of the README; `lanebench table DIR` prints them).

Setting: the paper's Sec. V and Table I (ellipse r1 = 1.3 m, r2 = 1 m, omega = 0.8 rad/s, r_hw = 0.2 m,
x0 = (1.1, 0.2, 0), 20 s at dt = 1 ms, alpha_1 = 0.004, alpha_2 = 0.08, alpha = 5, gamma = 0.001,
ubar = (5, 5), Q = I, R = I, l_N = 23, k_p = {cost.K_P:g}, c = {cost.C:g}, weights U[0, 1] from the run's seed, probing for
10 s). Choices the paper leaves open are the defaults of `et_adp` (see its docstring and the README
section); the ablation table varies each of them. "Updates" for the paper rows are feedback events
(eq. 36 firings, the `events` diagnostic; equal to the actuator updates of the trace for these rows).
Median [min–max] over seeds 0–{SEEDS - 1}. Lane safety is judged on the geometric lane for every row.

## The paper's numbers beside ours

{paper_table(p)}
{findings(p, a)}

{sensitivity(a)}

## Ablations (one choice at a time around the defaults, {SEEDS} seeds each)

"Feedback events" are eq. 36 firings (state sampled, critic updated); "actuator updates" are the
trace's command changes (every step when the feedforward or the weights are not held).

{ablation_table(a)}
## Figures 2-4 (seed 0), drawn by `lanebench plot DIR --run ID`

Runs: et_adp `{ids['et_adp']}`, et_adp_cbf `{ids['et_adp_cbf']}` in `{paper_dir}`.

{chr(10).join(fig_md)}
"""
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text(doc)
    print(f"wrote {args.doc} and {fig_dir}")


if __name__ == "__main__":
    main()
