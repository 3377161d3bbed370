"""Sweep throughput (issue 14's targets): per-run CPU on the robustness mix, the paper suite end to end,
parallel efficiency of 2 workers, and a long sweep on ``--dask local`` with its memory over time.

    python bench/bench_sweep.py                          # the short parts: mix, paper, parallel
    python bench/bench_sweep.py --parts dask             # 10,000 runs (20 s each) on --dask local: long
    python bench/bench_sweep.py --parts dask --dask-runs 1000 --dask-horizon 2
    python bench/bench_sweep.py --parts paper,parallel -- --traces none   # args after -- go to every `lanebench run`

Parts (``--parts``, comma-separated):
  mix       every controller row of bench/suites/robustness.toml, in this process: one untimed warm-up run
            per (row, reference) (per-process caches: gain schedules, NMPC builds), then ``--mix-draws``
            runs per (row, reference), each timed in CPU time (``time.process_time``) for the run
            (``run_one``: scenario, controller, simulate, metrics) and for storing it (``write_run``, its
            default trace format). Prints each row's mean per run, the mix's mean and the mean over the
            issue's five rows (lqr, lqr_20hz, nmpc_lane, et_adp_cbf, lqr_cbf_qp).
  paper     ``lanebench run paper`` through the CLI into a fresh folder: wall time and CPU (with its workers).
  parallel  the same runs (robustness.toml, every row, ``--parallel-draws`` draws per reference) through the
            CLI with --jobs 1 and --jobs 2, fresh folders: efficiency = T(1) / (2 T(2)) in wall time.
  dask      about ``--dask-runs`` runs of robustness.toml (every row, draws scaled up, ``--dask-horizon``)
            with ``--dask local --jobs --dask-workers`` (``--on pool``: the same sweep on the process pool):
            wall time, disk use of the results folder, and every ``--interval`` s the resident memory of the
            client (the CLI process) and of its worker processes, written to ``--dask-log`` (CSV) and
            summarised: memory at 10 %, 50 % and 95 % of the runs stored, the maximum (the end includes the
            summary the CLI writes) and the slope [MB per 1000 runs] between 10 % and 95 % (flat: near 0).
The CLI parts pass every argument after ``--`` on to ``lanebench run`` (e.g. a trace-storage option); the
in-process mix part does not. The load average is printed at the start and end of each part: on a shared
machine CPU shares are split between sessions (an efficiency measured under load says little), so quote it.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from pathlib import Path

from bench_scale import variant

from lanebench.compare.runner import current_code, run_one
from lanebench.compare.store import write_run
from lanebench.compare.suite import load_suite

ISSUE_ROWS = ("lqr", "lqr_20hz", "nmpc_lane", "et_adp_cbf", "lqr_cbf_qp")  # the mix of issue 14's 0.63 s per run
PARTS = ("mix", "paper", "parallel", "dask")


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"{one:.2f} / {five:.2f} / {fifteen:.2f}"


def children_cpu() -> float:
    """CPU [s] of every reaped child process (and their reaped children)."""
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return kids.ru_utime + kids.ru_stime


def lanebench_run(suite: str, out: Path, args: list[str], extra: list[str]) -> tuple[float, float]:
    """``lanebench run SUITE --out OUT ARGS EXTRA`` in a child process: (wall [s], CPU [s] with its workers)."""
    c0, t0 = children_cpu(), time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "lanebench", "run", suite, "--out", str(out), *args, *extra],
                          capture_output=True, text=True)
    if done.returncode:
        sys.exit(f"bench_sweep: lanebench run {suite} failed (exit {done.returncode}):\n{done.stderr}")
    return time.perf_counter() - t0, children_cpu() - c0


def part_mix(tmp: Path, draws: int) -> None:
    runs = load_suite("robustness").runs()
    code = current_code(runs)
    by_pair = defaultdict(list)
    for spec in runs:
        by_pair[spec.controller_id, spec.scenario_id].append(spec)
    print(f"## mix: robustness.toml, {draws} timed runs per (row, reference) after one warm-up; load {load()}")
    for specs in by_pair.values():  # warm-up: the first run of a row on a reference fills the caches
        record, trace = run_one(specs[0], code[specs[0].controller_id, specs[0].scenario_id])
        write_run(tmp, record, trace)
    rows = defaultdict(list)  # controller id -> [(run CPU, store CPU, status)]
    for (row, _), specs in by_pair.items():
        for spec in specs[1:1 + draws]:
            c0 = time.process_time()
            record, trace = run_one(spec, code[row, spec.scenario_id])
            c1 = time.process_time()
            write_run(tmp, record, trace)
            rows[row].append((c1 - c0, time.process_time() - c1, record["status"]))
    print("| row | runs | run CPU [s] | store CPU [s] | per run [s] |")
    print("|---|---|---|---|---|")
    for row, timed in rows.items():
        run = statistics.mean(t[0] for t in timed)
        store = statistics.mean(t[1] for t in timed)
        bad = sum(t[2] != "ok" for t in timed)
        name = f"{row} ({bad} not ok)" if bad else row
        print(f"| {name} | {len(timed)} | {run:.3f} | {store:.3f} | {run + store:.3f} |")

    def mean(ids):
        return statistics.mean(t[0] + t[1] for i in ids for t in rows[i])
    issue = [r for r in ISSUE_ROWS if r in rows]
    print(f"| **mix, every row** | {sum(map(len, rows.values()))} | | | **{mean(rows):.3f}** |")
    print(f"| **mix, issue 14's five rows** | {sum(len(rows[r]) for r in issue)} | | | **{mean(issue):.3f}** |")
    print(f"load at the end: {load()}")


def part_paper(tmp: Path, extra: list[str]) -> None:
    start = load()
    wall, cpu = lanebench_run("paper", tmp / "paper", [], extra)
    print(f"## paper: `lanebench run paper` (CLI, fresh folder{', ' + ' '.join(extra) if extra else ''}): "
          f"wall {wall:.2f} s, CPU {cpu:.2f} s; load {start} at the start, {load()} at the end")


def part_parallel(tmp: Path, draws: int, extra: list[str]) -> None:
    suite = variant(tmp, draws)
    n = len(load_suite(str(suite)).runs())
    lanebench_run(str(suite), tmp / "warmup", ["--jobs", "2", "--only", "lqr"], extra)  # imports into the page cache
    start = load()
    t1, c1 = lanebench_run(str(suite), tmp / "serial", ["--jobs", "1"], extra)
    t2, c2 = lanebench_run(str(suite), tmp / "pool", ["--jobs", "2"], extra)
    idle = "" if os.getloadavg()[0] < 0.5 and float(start.split()[0]) < 0.5 else " (the machine was NOT idle)"
    print(f"## parallel: {n} runs (robustness.toml, {draws} draws per reference), CLI, fresh folders; "
          f"load {start} at the start, {load()} at the end{idle}")
    print("| workers | wall [s] | CPU [s] |")
    print("|---|---|---|")
    print(f"| 1 | {t1:.1f} | {c1:.1f} |")
    print(f"| 2 | {t2:.1f} | {c2:.1f} |")
    print(f"efficiency T(1) / (2 T(2)) = {t1 / (2 * t2):.0%}; CPU ratio (2 workers / 1) = {c2 / c1:.2f}")


def rss_mb(proc) -> float:
    import psutil
    try:
        return proc.memory_info().rss / 2 ** 20
    except psutil.Error:
        return 0.0


def monitor(pid: int, out: Path, interval: float, samples: list, stop: threading.Event) -> None:
    """Every ``interval`` s: (elapsed [s], runs stored, client RSS [MB], workers' RSS [MB], processes, load)."""
    import psutil
    client, t0 = psutil.Process(pid), time.perf_counter()
    runs = out / "runs"
    while not stop.wait(interval):
        kids = client.children(recursive=True)
        try:
            done = sum(1 for e in os.scandir(runs) if e.name.endswith(".json"))
        except FileNotFoundError:
            done = 0
        samples.append((time.perf_counter() - t0, done, rss_mb(client), sum(rss_mb(k) for k in kids), len(kids),
                        os.getloadavg()[0]))


def disk_mb(folder: Path) -> float:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file()) / 2 ** 20


def slope(samples, column: int, lo: float, hi: float) -> float:
    """Least-squares slope of a memory column [MB] against runs done, per 1000 runs, for lo <= done <= hi."""
    pts = [(s[1], s[column]) for s in samples if lo <= s[1] <= hi]
    if len(pts) < 3:
        return math.nan
    mx, my = statistics.mean(p[0] for p in pts), statistics.mean(p[1] for p in pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return 1000 * sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx if sxx else math.nan


def at_fraction(samples, n: int, frac: float):
    """The first sample with at least frac n runs stored."""
    return next((s for s in samples if s[1] >= frac * n), samples[-1] if samples else None)


def part_dask(tmp: Path, args, extra: list[str]) -> None:
    rows = len({r.controller_id for r in load_suite("robustness").runs()})
    draws = math.ceil(args.dask_runs / (2 * rows))  # two references
    suite = variant(tmp, draws, horizon=args.dask_horizon)
    n = 2 * rows * draws
    out = args.keep or tmp / "dask"
    where = ["--dask", "local"] if args.on == "dask" else []
    cmd = [sys.executable, "-m", "lanebench", "run", str(suite), "--out", str(out), *where,
           "--jobs", str(args.dask_workers), "--fresh", "--allow-large", *extra]
    start = load()
    samples, stop = [], threading.Event()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    watcher = threading.Thread(target=monitor, args=(proc.pid, out, args.interval, samples, stop), daemon=True)
    watcher.start()
    _, err = proc.communicate()
    wall = time.perf_counter() - t0
    stop.set()
    watcher.join()
    if proc.returncode:
        sys.exit(f"bench_sweep: the dask sweep failed (exit {proc.returncode}):\n{err}")
    log = args.dask_log
    with open(log, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["elapsed_s", "runs_stored", "client_rss_mb", "workers_rss_mb", "processes", "load1"])
        w.writerows([f"{v:.3f}" if isinstance(v, float) else v for v in s] for s in samples)
    disk = disk_mb(out)
    print(f"## dask: {n} runs (robustness.toml, {rows} rows x 2 references x {draws} draws, horizon "
          f"{args.dask_horizon:g} s{', ' + ' '.join(extra) if extra else ''}), {' '.join(where) or 'process pool'}, "
          f"{args.dask_workers} workers; load {start} at the start, {load()} at the end")
    print(f"wall {wall:.0f} s ({n / wall:.1f} runs/s); disk {disk:.0f} MB ({disk / n * 1000:.0f} MB per 1000 runs); "
          f"{len(samples)} memory samples every {args.interval:g} s in {log}")
    print("| memory [MB] | at 10 % | at 50 % | at 95 % | max | slope 10-95 % [MB / 1000 runs] |")
    print("|---|---|---|---|---|---|")
    for name, col in (("client (the CLI process)", 2), ("workers (sum)", 3)):
        marks = [at_fraction(samples, n, f) for f in (0.1, 0.5, 0.95)]
        cells = " | ".join(f"{m[col]:.0f}" if m else "-" for m in marks)
        top = max((s[col] for s in samples), default=math.nan)
        print(f"| {name} | {cells} | {top:.0f} | {slope(samples, col, 0.1 * n, 0.95 * n):+.2f} |")


def main() -> None:
    argv = sys.argv[1:]
    extra = argv[argv.index("--") + 1:] if "--" in argv else []
    argv = argv[:argv.index("--")] if "--" in argv else argv
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 epilog="arguments after -- are passed on to every `lanebench run`")
    ap.add_argument("--parts", default="mix,paper,parallel", help=f"comma-separated, of {', '.join(PARTS)} "
                    "(default: mix,paper,parallel)")
    ap.add_argument("--mix-draws", type=int, default=2, help="timed runs per (row, reference) in mix (default 2)")
    ap.add_argument("--parallel-draws", type=int, default=2, help="draws per reference in parallel (default 2)")
    ap.add_argument("--dask-runs", type=int, default=10_000, help="runs of the dask sweep (default 10000)")
    ap.add_argument("--dask-horizon", type=float, default=20.0, help="horizon of each dask run [s] (default 20)")
    ap.add_argument("--dask-workers", type=int, default=2, help="LocalCluster workers (default 2)")
    ap.add_argument("--interval", type=float, default=2.0, help="memory sampling interval [s] (default 2)")
    ap.add_argument("--dask-log", type=Path, default=Path("bench_sweep_memory.csv"),
                    help="CSV of the memory samples (default: ./bench_sweep_memory.csv)")
    ap.add_argument("--on", choices=("dask", "pool"), default="dask",
                    help="where the dask part's sweep runs: --dask local (default) or the process pool, to compare")
    ap.add_argument("--keep", type=Path, help="results folder of the dask sweep (default: a temporary one)")
    args = ap.parse_args(argv)
    parts = [p for p in args.parts.split(",") if p]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        ap.error(f"--parts: unknown part {unknown[0]!r}; choose from {', '.join(PARTS)}")
    print(f"bench_sweep: {os.cpu_count()} cores, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, "
          f"load average {load()}")
    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        if "mix" in parts:
            part_mix(tmp / "mix", args.mix_draws)
        if "paper" in parts:
            part_paper(tmp, extra)
        if "parallel" in parts:
            part_parallel(tmp, args.parallel_draws, extra)
        if "dask" in parts:
            part_dask(tmp, args, extra)


if __name__ == "__main__":
    main()
