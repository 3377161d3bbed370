"""Falsification benchmark (issue 11): CMA-ES against uniform random search on rare violations.

1. rare: lqr and lqr at 20 Hz on the figure-eight of robustness.toml (initial offset in
   (-O, O) r_hw, heading error in (-H, H) rad, constant disturbance (0.1, 0.2) scaled by
   disturbance_scale in (-S, S), no noise). robustness.toml has O = 0.8, H = 0.3, S = 1; shrinking
   S alone leaves about 4 % of the box violating (the corners |offset| > 0.6 with the heading
   pointing out of the lane), so the defaults shrink the box as well, to O = 0.7, H = 0.25, S = 0.1.
   Per method and falsifier seed (--seeds of them): success within --budget runs and the runs to
   the first violation. Random search spends its whole budget, so its draws also estimate the
   fraction p of the box that violates (with a Wilson 95 % interval); CMA-ES stops at its first violation.
The controller rows are those of the shipped robustness.toml and paper.toml.
2. guarantee: lqr_cbf_qp with the look-ahead barrier on the paper ellipse, starts with h_l(0) >= 0
   (offset in (-0.5, 0.5) r_hw, heading in (-0.3, 0.3) rad, look-ahead 0.05 m), no disturbance or
   noise: the best (lowest) margin CMA-ES reaches.
3. paper: every row of paper.toml on the ellipse box of robustness.toml (offset, heading, noise
   and disturbance scale), one CMA-ES search each.

Every run uses --horizon seconds (short, so the benchmark fits a small shared machine; the
violations of these boxes happen in the initial transient) at dt = 1 ms.

    python bench/bench_falsify.py [--seeds 10] [--budget 100] [--horizon 1.5] [--scale 0.1] [--offset 0.7]
        [--heading 0.25] [--paper-budget 30] [--jobs 2] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

from lanebench.compare.falsify import falsify
from lanebench.compare.stats import wilson
from lanebench.compare.suite import load_suite, shipped_suites

HEADER = """name = "{name}"
seed = 2026
[scenario_defaults]
horizon = {horizon}
dt = 0.001
lane_half_width = 0.2
limits = {{ v_max = 6.04, w_max = 6.04 }}
"""
def write(folder: Path, name: str, text: str) -> str:
    path = folder / f"{name}.toml"
    path.write_text(text)
    return str(path)


def controller_rows(name: str) -> str:
    """The [[controllers]] tables of a shipped suite, as text."""
    text = shipped_suites()[name].read_text()
    return text[text.index("[[controllers]]"):]


def rare_suite(folder: Path, horizon: float, scale: float, offset: float, heading: float) -> str:
    return write(folder, "rare", HEADER.format(name="rare", horizon=horizon) + f"""
[[scenarios]]
id = "figure_eight"
reference = {{ kind = "figure_eight", a = 1.5, omega = 0.5 }}
disturbance = [0.1, 0.2]
sweep = {{ mode = "random", draws = 1, offset = [{-offset}, {offset}], heading = [{-heading}, {heading}], disturbance_scale = [{-scale}, {scale}] }}
""" + controller_rows("robustness"))


def guarantee_suite(folder: Path, horizon: float) -> str:
    return write(folder, "guarantee", HEADER.format(name="guarantee", horizon=horizon) + """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
sweep = { mode = "random", draws = 1, offset = [-0.5, 0.5], heading = [-0.3, 0.3] }
""" + controller_rows("robustness"))


def paper_suite(folder: Path, horizon: float) -> str:
    """paper.toml's controller rows on the ellipse scenario of robustness.toml."""
    return write(folder, "paper_box", HEADER.format(name="paper_box", horizon=horizon) + """
noise_std = [0.01, 0.01, 0.01]
disturbance = [0.1, 0.2]
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
sweep = { mode = "random", draws = 1, offset = [-0.8, 0.8], heading = [-0.3, 0.3], noise_scale = [0.0, 1.0], disturbance_scale = [-1.0, 1.0] }
""" + controller_rows("paper"))


def median_or_censored(values: list, budget: int) -> str:
    """Median of the runs to the first violation, counting a failed search as > budget."""
    ranked = sorted(v if v is not None else math.inf for v in values)
    med = statistics.median_low(ranked) if len(ranked) % 2 else statistics.median(ranked)
    return f"> {budget}" if math.isinf(med) else f"{med:g}"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--budget", type=int, default=100)
    p.add_argument("--horizon", type=float, default=1.5)
    p.add_argument("--scale", type=float, default=0.1, help="disturbance_scale range (-S, S) of the rare case")
    p.add_argument("--offset", type=float, default=0.7, help="offset range (-O, O) of the rare case [r_hw]")
    p.add_argument("--heading", type=float, default=0.25, help="heading range (-H, H) of the rare case [rad]")
    p.add_argument("--paper-budget", type=int, default=30)
    p.add_argument("--jobs", type=int, default=os.cpu_count())
    p.add_argument("--out", type=Path, default=Path("bench-results/falsify"))
    p.add_argument("--skip", nargs="*", default=[], choices=("rare", "guarantee", "paper"))
    args = p.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    report = {"load_before": os.getloadavg(), "machine": f"{platform.node()} {platform.processor() or platform.machine()}",
              "cores": os.cpu_count(), "args": {k: str(v) for k, v in vars(args).items()}}
    lines = []
    if "rare" not in args.skip:
        suite = load_suite(rare_suite(args.out, args.horizon, args.scale, args.offset, args.heading))
        lines += [f"rare case: figure-eight, horizon {args.horizon} s, offset in (-{args.offset}, {args.offset}) r_hw, "
                  f"heading in (-{args.heading}, {args.heading}) rad, disturbance_scale in (-{args.scale}, {args.scale}), "
                  f"budget {args.budget}, {args.seeds} falsifier seeds", "",
                  "| controller | method | success | median runs to 1st violation | runs to 1st violation per seed | "
                  "violating fraction of uniform draws |", "|---|---|---|---|---|---|"]
        for cid in ("lqr", "lqr_20hz"):
            for method in ("cmaes", "random"):
                firsts, hits, draws = [], 0, 0
                for seed in range(args.seeds):
                    (s,) = falsify(suite, args.out / "rare", controllers=[cid], budget=args.budget, method=method,
                                   seed=seed, jobs=args.jobs, until_violation=method == "cmaes")
                    firsts.append(s.evals_to_violation)
                    hits += sum(m < 0 for m in s.margins)
                    draws += s.evaluations
                lo, hi = wilson(hits, draws)
                frac = f"{hits}/{draws} = {hits / draws:.2%} [{lo:.2%}, {hi:.2%}]" if method == "random" else "–"
                ok = sum(f is not None for f in firsts)
                lines.append(f"| {cid} | {method} | {ok}/{args.seeds} | {median_or_censored(firsts, args.budget)} | "
                             f"{', '.join('–' if f is None else str(f) for f in firsts)} | {frac} |")
                report[f"rare/{cid}/{method}"] = {"firsts": firsts, "hits": hits, "draws": draws}
                print(lines[-1], flush=True)
        lines.append("")
    if "guarantee" not in args.skip:
        suite = load_suite(guarantee_suite(args.out, args.horizon))
        best = []
        for seed in range(min(args.seeds, 3)):
            (s,) = falsify(suite, args.out / "guarantee", controllers=["lqr_cbf_qp"], budget=args.budget // 2,
                           seed=seed, jobs=args.jobs)
            best.append((s.best_margin, s.evaluations, s.draws[s.best]))
        lines += [f"guarantee: lqr_cbf_qp (lookahead) on the ellipse, offset (-0.5, 0.5) r_hw, heading (-0.3, 0.3), "
                  f"no disturbance, horizon {args.horizon} s: best margins "
                  + "; ".join(f"{m:.4g} m after {n} runs at {json.dumps(d)}" for m, n, d in best), ""]
        report["guarantee"] = best
        print(lines[-2], flush=True)
    if "paper" not in args.skip:
        suite = load_suite(paper_suite(args.out, args.horizon))
        searches = falsify(suite, args.out / "paper", budget=args.paper_budget, seed=0, jobs=args.jobs)
        lines += [f"paper rows on the robustness ellipse box, CMA-ES, budget {args.paper_budget}, horizon {args.horizon} s",
                  "", "| controller | best margin [m] | violation | runs to 1st violation |", "|---|---|---|---|"]
        for s in searches:
            lines.append(f"| {s.controller_id} | {s.best_margin:.4g} | {'yes' if s.best_margin < 0 else 'no'} | "
                         f"{s.evals_to_violation or '–'} |")
            print(lines[-1], flush=True)
        report["paper"] = {s.controller_id: [s.best_margin, s.evals_to_violation] for s in searches}
    report.update(load_after=os.getloadavg(), wall_s=time.time() - t_start,
                  date_utc=time.strftime("%Y-%m-%d %H:%M", time.gmtime()))
    lines.append(f"\n{report['date_utc']} UTC, {report['cores']} cores ({report['machine']}), wall {report['wall_s']:.0f} s, "
                 f"load average {report['load_before'][0]:.1f} before, {report['load_after'][0]:.1f} after")
    (args.out / "bench_falsify.json").write_text(json.dumps(report, indent=1, default=str))
    (args.out / "bench_falsify.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
