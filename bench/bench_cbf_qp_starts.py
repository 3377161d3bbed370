"""CBF-QP filters over random starts inside the lane (the draws of bench_nmpc_lane.py): how many starts lie
outside the certified set C_l (h_l(0) < 0), which runs leave the geometric lane (all, and among certified
starts), and the updates and minimum inter-event time of the event-triggered row. No noise, no disturbance.

    python bench/bench_cbf_qp_starts.py [--starts 40] [--horizon 10] [--references ...] [--settings ...]
"""

from __future__ import annotations

import os

import lanebench  # noqa: F401  (first: one BLAS thread before numpy loads)
import numpy as np
from bench_nmpc_lane import closed_loops, scenario_sets

from lanebench.compare.metrics import metrics

ROWS = {
    "lqr_cbf_qp, start = fixed": dict(start="fixed"),
    "lqr_cbf_qp (start = shrink)": dict(),
    "lqr_cbf_qp_et (shrink)": dict(trigger={"kind": "safety_event", "margin": 0.05, "sigma": 0.1, "eps": 0.02}),
}


def main() -> None:
    sets, chosen = scenario_sets(__doc__.splitlines()[0], [
        "reference", "row", "starts with h_l(0) < 0", "runs leaving the lane", "of them certified", "min h_l [m]",
        "updates (median)", "min inter-event [ms]"])
    for name, label, runs in closed_loops(sets, ROWS, chosen, "cbf_qp", nominal="lqr"):
        uncertified = left = left_certified = 0
        h_min, updates, gap = np.inf, [], np.inf
        for sc, tr in runs:
            m, d = metrics(tr, sc), tr.diagnostics
            certified = d["start_certified"] == 1.0
            uncertified += not certified
            left += m["violated"]
            left_certified += m["violated"] and certified
            h_min = min(h_min, d["h_min"])
            updates.append(m["updates"])
            gap = min(gap, m["min_interevent"])
        print(f"| {name} | {label} | {uncertified}/{len(runs)} | {left}/{len(runs)} | {left_certified} | "
              f"{h_min:.2e} | {np.median(updates):.0f} | {gap * 1e3:.0f} |", flush=True)
    print(f"load after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
