"""NMPC lane constraint over random starts inside the lane: geometric-lane violations, solver failures and
fallbacks of every lane setting, on the paper ellipse, the figure-eight and the sine.

Each start: a lane half-width r_hw uniform in [0.08, 0.2] m, a path point c(s0) with s0 uniform in
[-1.2, 1.2] s (the robot leads or lags the reference, which starts at s = 0), a lateral offset uniform in
(-0.9, 0.9) r_hw along the path normal there, and a heading error uniform in (-0.3, 0.3) rad from the path
tangent. Box |v|, |w| <= 6.04, dt = 1 ms. Safety is judged on the plant state at every step (geometric lane).

    python bench/bench_nmpc_lane.py [--starts 40] [--horizon 10] [--references ellipse sine] [--settings 0 2]
"""

from __future__ import annotations

import argparse
import math
import os
import platform
from datetime import datetime, timezone

import lanebench  # noqa: F401  (first: one BLAS thread before numpy loads)
import numpy as np

from lanebench.compare.simulate import simulate
from lanebench.controllers import make
from lanebench.plants import Ellipse, FigureEight, Limits, Scenario, Sine

REFERENCES = {"ellipse": Ellipse(), "figure_eight": FigureEight(), "sine": Sine()}
SETTINGS = {
    "hard, geometric (default)": dict(lane="hard"),
    "soft, geometric": dict(lane="soft"),
    "hard, paper offset": dict(lane="hard", lane_offset="paper"),
    "soft, paper offset": dict(lane="soft", lane_offset="paper"),
}


def random_start(ref, rng, horizon: float) -> Scenario:
    """One random scenario inside the lane (module docstring)."""
    r_hw = rng.uniform(0.08, 0.2)
    s0 = rng.uniform(-1.2, 1.2)
    (c,), (tan,) = ref.path_frames([s0])
    d = rng.uniform(-0.9, 0.9) * r_hw
    th = math.atan2(tan[1], tan[0]) + rng.uniform(-0.3, 0.3)
    x0 = (c[0] - d * tan[1], c[1] + d * tan[0], th)
    return Scenario(ref, r_hw, x0, Limits.symmetric(6.04, 6.04), horizon=horizon)


def scenario_sets(description: str, columns: list[str]) -> tuple[list[tuple[str, list[Scenario]]], list[int]]:
    """Parse the command line, print the date, machine and load and the header of a Markdown table with these
    columns; (each chosen reference's random starts, the chosen row indices or [] for all)."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--starts", type=int, default=40)
    ap.add_argument("--horizon", type=float, default=10.0)
    ap.add_argument("--references", nargs="+", choices=list(REFERENCES), default=list(REFERENCES))
    ap.add_argument("--settings", nargs="+", type=int, help="indices of the rows to run (default: all)")
    args = ap.parse_args()
    print(f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC, {platform.machine()}, load {os.getloadavg()}")
    print("| " + " | ".join(columns) + " |\n|" + "---|" * len(columns))
    sets = []
    for name in args.references:
        ref, rng = REFERENCES[name], np.random.default_rng(12)
        sets.append((name, [random_start(ref, rng, args.horizon) for _ in range(args.starts)]))
    return sets, args.settings or []


def closed_loops(sets, rows: dict, chosen: list[int], kind: str, **fixed):
    """(reference name, row label, [(scenario, trace), ...]) for each chosen row of ``rows`` (label -> config
    of ``kind``) on every start; a run that does not end ``ok`` stops the benchmark."""
    for name, scenarios in sets:
        for i, (label, params) in enumerate(rows.items()):
            if chosen and i not in chosen:
                continue
            runs = []
            for sc in scenarios:
                tr = simulate(make(kind, **fixed, **params), sc, seed=0)
                if tr.status != "ok":
                    raise SystemExit(f"{name} {label}: {tr.status}: {tr.message}")
                runs.append((sc, tr))
            yield name, label, runs


def main() -> None:
    sets, chosen = scenario_sets(__doc__.splitlines()[0], [
        "reference", "setting", "runs leaving the lane", "worst excursion [m]", "runs with a failed solve", "failures",
        "fallbacks", "update p50 [ms]"])
    for name, label, runs in closed_loops(sets, SETTINGS, chosen, "nmpc"):
        left, worst, failed, failures, fallbacks, times = 0, 0.0, 0, 0, 0, []
        for sc, tr in runs:
            excess = np.abs(sc.lane.offsets(tr.x, tr.t, "geometric")).max() - sc.lane_half_width
            left += excess > 0
            worst = max(worst, excess)
            failed += tr.diagnostics["failures"] > 0
            failures += int(tr.diagnostics["failures"])
            fallbacks += int(tr.diagnostics["fallbacks"])
            times.append(tr.update_time)
        p50 = np.median(np.concatenate(times)) * 1e3
        print(f"| {name} | {label} | {left}/{len(runs)} | {max(worst, 0.0):.4f} | {failed}/{len(runs)} | "
              f"{failures} | {fallbacks} | {p50:.3f} |", flush=True)
    print(f"load after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
