"""The ``lanebench`` command line: run suites, list what is available, print tables.

Exit status: 0 done; 1 ``run`` finished but some run ended with status ``error``; 2 bad input (one
line naming the file, the field and the value; options are checked before anything is printed);
130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import warnings
from dataclasses import MISSING, fields
from pathlib import Path

from lanebench import __version__
from lanebench.plants.errors import LanebenchError

DEFAULT_SUITE = "paper"
LARGE_HELP = ("run a suite above the work-size limits (100000 runs, 1000000 steps per run, 10^9 steps) "
              "or whose traces may not fit on the disk")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lanebench", description="Compare safe lane-following controllers "
                                "for a unicycle robot on one shared plant, lane and reference.")
    p.add_argument("--version", action="version", version=f"lanebench {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a suite and print its comparison table")
    run.add_argument("suite", nargs="?", default=DEFAULT_SUITE,
                     help=f"a shipped suite name or a .toml file (default: {DEFAULT_SUITE})")
    run.add_argument("--out", help="results folder (default: ./lanebench-results/<suite name>)")
    run.add_argument("--jobs", type=int, help="worker processes (default: all cores; 1 runs serially); "
                     "with --dask local the number of Dask workers")
    run.add_argument("--dask", metavar="ADDRESS", help="run on Dask: 'local' starts a LocalCluster, "
                     "tcp://HOST:PORT connects to a running scheduler (needs the [dask] extra)")
    run.add_argument("--only", nargs="+", metavar="ID", help="run only these controller, scenario or run ids")
    run.add_argument("--seeds", type=int, metavar="N", help="override the suite's seeds with 0..N-1")
    run.add_argument("--fresh", action="store_true", help="ignore earlier results in the folder")
    run.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                     help="import MODULE first (e.g. one that @register's a controller); found on sys.path "
                     "or in the suite file's folder; repeatable")
    run.add_argument("--allow-large", action="store_true", help=LARGE_HELP)
    run.add_argument("--mix", action="store_true", help="allow the results folder to hold another suite's runs")
    run.add_argument("--traces", metavar="LEVEL", help="what to store of each run's trace: full (every step), "
                     "decimated (every 10 ms, the worst-margin and first-violation steps, every update flag) or "
                     "none; overrides the suite's traces key (default: decimated). Metrics are the same for all")

    sub.add_parser("list", help="controllers (with source and status), references and shipped suites")

    table = sub.add_parser("table", help="print the comparison table of a results folder")
    table.add_argument("dir", type=Path)
    table.add_argument("--format", choices=("md", "csv", "latex"), default="md")
    table.add_argument("--metrics", nargs="+", metavar="NAME", help="columns (default: the main ones)")
    table.add_argument("--stats", action="store_true", help="mean [bootstrap 95%% CI], median and violation rate "
                       "[Wilson 95%%] per (scenario, controller), best per column in bold; with --format csv "
                       "numbers (<metric>_mean, _ci_lo, _ci_hi, _median, _n)")
    table.add_argument("--ci", choices=("percentile", "bca"), default="percentile", help="with --stats: the "
                       "bootstrap CI of the mean, percentile (default) or bias-corrected and accelerated (scipy)")
    table.add_argument("--layout", choices=("wide", "long"), default="wide", help="with --stats: wide (a row per "
                       "scenario and controller, in LaTeX one table per metric group) or long (a row per metric)")
    table.add_argument("--ids", action="store_true", help="one row per run: scenario, controller, seed, status, "
                       "run id (for plot --run)")
    table.add_argument("--baseline", metavar="ID", help="with --stats: also the paired comparison (Wilcoxon "
                       "signed-rank, rank-biserial r) of every controller against this one")

    report = sub.add_parser("report", help="write DIR/report.md: statistics, paired comparison, figures, "
                            "provenance and the command that reproduces it")
    report.add_argument("dir", type=Path)
    report.add_argument("--baseline", metavar="ID", help="controller to compare against (default: the first)")
    report.add_argument("--dest", type=Path, help="the Markdown file (default: DIR/report.md)")
    fal = sub.add_parser("falsify", help="search each controller's worst case (lowest min_margin) over the "
                         "scenarios' sweep boxes; write counterexample suites, curves and a table")
    fal.add_argument("suite", help="a shipped suite name or a .toml file whose scenarios declare a sweep")
    fal.add_argument("--controllers", nargs="+", metavar="ID", help="only these controller ids")
    fal.add_argument("--scenarios", nargs="+", metavar="ID", help="only these scenario ids")
    fal.add_argument("--budget", type=int, default=200, help="runs per (scenario, controller) (default: 200)")
    fal.add_argument("--method", choices=("cmaes", "random"), default="cmaes",
                     help="CMA-ES with restarts (default) or uniform random search")
    fal.add_argument("--seed", type=int, default=0, help="falsifier seed (default: 0)")
    fal.add_argument("--until-violation", action="store_true", help="stop each search at its first violation")
    fal.add_argument("--out", help="results folder (default: ./lanebench-results/<suite name>/falsify)")
    fal.add_argument("--jobs", type=int, help="worker processes, as for run")
    fal.add_argument("--dask", metavar="ADDRESS", help="run on Dask, as for run")
    fal.add_argument("--format", choices=("md", "csv", "latex"), default="md", help="format of the printed table")
    fal.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                     help="import MODULE first, as for run; repeatable")
    fal.add_argument("--allow-large", action="store_true", help=LARGE_HELP)
    plot = sub.add_parser("plot", help="figures of a results folder: one run's Figs. 2-4 and inputs, or the suite's "
                          "margin and Pareto plots (PNG and PDF)")
    plot.add_argument("dir", type=Path)
    plot.add_argument("--run", metavar="RUN", help="one run: its id or CONTROLLER[/SCENARIO][@SEED] matching one "
                      "run; its trajectory, states and events figures")
    plot.add_argument("--overlay", metavar="SCENARIO[@SEED]", help="every controller's path for one scenario and "
                      "seed (default: its first seed) in one lane -> overlay_<scenario>_seed<seed>")
    plot.add_argument("--animate", action="store_true", help="with --run: also trajectory.gif, the robot moving "
                      "along its path (100 frames, Pillow)")
    plot.add_argument("--dest", type=Path, help="output folder (default: DIR/figures[/ID])")
    plot.add_argument("--format", nargs="+", choices=("png", "pdf"), default=["png", "pdf"])
    plot.add_argument("--style", default="default", help="default, or paper: 8 pt text, single column "
                      "wide (3.5 in; double, 7.16 in, for panels side by side), no titles")
    plot.add_argument("--width", metavar="IN", help="figure width: single (3.5 in), double (7.16 in) or inches")
    return p


class _Progress:
    """A tqdm bar with rate and ETA; runs already finished before this invocation count as its start."""

    def __init__(self):
        self.bar = None

    def __call__(self, done: int, total: int) -> None:
        from tqdm import tqdm
        tqdm.monitor_interval = 0  # no monitor thread: the process pool may fork
        if self.bar is None:
            self.bar = tqdm(total=total, initial=done, unit="run", file=sys.stderr, disable=None,
                            dynamic_ncols=True, smoothing=0.1)
        else:
            self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _interruptible(out: Path, work):
    """work(progress_bar) under a progress bar; on Ctrl-C say what was kept and return None (exit 130)."""
    bar = _Progress()
    try:
        result = work(bar)
    except KeyboardInterrupt:
        bar.close()
        print(f"lanebench: interrupted; finished runs are kept in {out} (rerun the same command to continue)",
              file=sys.stderr)
        return None
    bar.close()
    return result


def _results_folder(given: str | None, default: Path, work=None, allow_large: bool = False) -> Path:
    """The --out folder, created and writable, or LanebenchError: never '' (the current folder by accident),
    never a file; with the suite's ``work`` (``WorkSize``), room on its disk for the traces' upper bound."""
    if given == "":
        raise LanebenchError(f"--out: '' is not a folder name (leave --out out for the default {default})")
    out = Path(given) if given is not None else default
    if out.exists() and not out.is_dir():
        raise LanebenchError(f"--out: {out} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as exc:
        raise LanebenchError(f"--out: cannot write the results folder {out}: {exc.strerror or exc}") from None
    free = shutil.disk_usage(out).free
    if work is not None and not allow_large and work.trace_bytes > free:
        raise LanebenchError(f"--out: the traces may need up to {work.trace_bytes / 1e9:.3g} GB ({work}) but "
                             f"{out} has {free / 1e9:.3g} GB free; pass --allow-large to run it anyway")
    return out


def cmd_run(args) -> int:
    # Only what runs before the pool starts is imported here (pandas and the tables come after it).
    from lanebench.compare.runner import DASK_INSTALL_HINT, check_mixing, dask_available, run_suite, select
    from lanebench.compare.store import folder_lock, record_invocation, summary_row
    from lanebench.compare.suite import load_suite

    if args.jobs is not None and args.jobs < 1:
        raise LanebenchError(f"--jobs: must be at least 1, got {args.jobs}")
    if args.seeds is not None and args.seeds < 1:
        raise LanebenchError(f"--seeds: must be at least 1, got {args.seeds}")
    if args.dask is not None and not dask_available():
        raise LanebenchError(f"--dask: {DASK_INSTALL_HINT}")
    suite = load_suite(args.suite, seeds=args.seeds, imports=tuple(args.imports), allow_large=args.allow_large,
                       traces=args.traces)
    select(suite.runs(), args.only)  # an unknown --only id fails before anything is written
    out = _results_folder(args.out, Path("lanebench-results") / suite.name, suite.work, args.allow_large)
    with folder_lock(out, f"lanebench run {args.suite}"):  # before invocation.json is written
        if not args.mix:
            check_mixing(out, suite.name)
        record_invocation(out, suite.path, seeds=args.seeds, only=args.only, fresh=args.fresh, imports=args.imports,
                          mix=args.mix, traces=args.traces)
        records = _interruptible(out, lambda bar: run_suite(
            suite, out, jobs=args.jobs, only=args.only, fresh=args.fresh, progress=bar, dask=args.dask,
            notify=lambda line: print(f"lanebench: {line}", file=sys.stderr), mix=args.mix))
    if records is None:
        return 130
    import pandas as pd

    from lanebench.compare.tables import COMPARISON_NOTE, comparison, render
    summary = pd.DataFrame([summary_row(r) for r in records])
    print(render(comparison(summary), note=COMPARISON_NOTE), end="")
    failed = [r for r in records if r["status"] != "ok"]
    for r in failed:
        last = r["message"].strip().splitlines()[-1] if r["message"].strip() else ""
        print(f"lanebench: run {r['run_id']} ({r['scenario_id']} / {r['controller_id']} / seed {r['seed']}): "
              f"{r['status']}: {last}", file=sys.stderr)
    print(f"results: {out}", file=sys.stderr)
    return 1 if any(r["status"] == "error" for r in records) else 0


def cmd_falsify(args) -> int:
    from lanebench.compare import falsify as fz
    from lanebench.compare.runner import DASK_INSTALL_HINT, dask_available
    from lanebench.compare.store import folder_lock
    from lanebench.compare.suite import load_suite

    if args.jobs is not None and args.jobs < 1:
        raise LanebenchError(f"--jobs: must be at least 1, got {args.jobs}")
    if args.dask is not None and not dask_available():
        raise LanebenchError(f"--dask: {DASK_INSTALL_HINT}")
    suite = load_suite(args.suite, imports=tuple(args.imports), allow_large=args.allow_large)
    options = dict(controllers=args.controllers, scenarios=args.scenarios, budget=args.budget, method=args.method,
                   seed=args.seed, until_violation=args.until_violation)
    fz.check_options(suite, args.controllers, args.scenarios, args.budget, args.method, args.seed)  # before writing
    out = _results_folder(args.out, Path("lanebench-results") / suite.name / "falsify")
    with folder_lock(out, f"lanebench falsify {args.suite}"):
        searches = _interruptible(out, lambda bar: fz.falsify(suite, out, jobs=args.jobs, dask=args.dask,
                                                              progress=bar, **options))
        if searches is None:
            return 130
        fz.write_outputs(suite, searches, out, fz.command_line(args.suite, out, args.imports, **options))
    print(fz.render_table(fz.summary_table(searches), args.format), end="")
    print(f"results: {out} (worst cases as suites in {out / 'worst-cases'})", file=sys.stderr)
    return 0


def cmd_list(args) -> int:
    from lanebench import controllers
    from lanebench.compare.suite import shipped_suites
    from lanebench.plants import reference_kinds

    entries = sorted(controllers.available(check=True).items())
    kinds = reference_kinds(check=True)
    width = max(len(entry.source) for entry in [*(e for _, e in entries), *kinds.values()])
    print("controllers:")
    for name, entry in entries:
        print(f"  {name:<16} {entry.source:<{width}}  {entry.status}")
    print("references:")
    for kind, entry in kinds.items():
        params = "" if entry.error else "  " + ", ".join(
            f"{f.name}={f.default}" if f.default is not MISSING else f"{f.name} (required)"
            for f in sorted(fields(entry.target), key=lambda f: f.default is not MISSING))
        print(f"  {kind:<16} {entry.source:<{width}}  {entry.status}{params}")
    print("suites:")
    for name, path in sorted(shipped_suites().items()):
        print(f"  {name:<16} {path}")
    return 0


def cmd_table(args) -> int:
    from lanebench.compare.tables import (COMPARISON_NOTE, DEFAULT_METRICS, comparison, latex_tables, load_summary,
                                          render, run_table)
    if args.layout != "wide" and not args.stats:
        raise LanebenchError("--layout: needs --stats")
    if args.ids and (args.stats or args.metrics):
        raise LanebenchError("--ids: lists the runs; not with --stats or --metrics")
    if args.baseline and not args.stats:
        raise LanebenchError("--baseline: needs --stats")
    summary = load_summary(args.dir)
    if args.ids:
        print(render(run_table(summary), args.format, note="" if args.format == "md" else "Runs.",
                     label="tab:runs"), end="")
        return 0
    label = f"tab:{summary['suite'].iloc[0]}" if len(summary) else "tab:lanebench"
    if not args.stats:
        metrics = args.metrics or DEFAULT_METRICS
        if args.format == "latex":  # one table per metric group: each fits \linewidth
            text = latex_tables(lambda ms, _: (comparison(summary, ms), None), metrics, COMPARISON_NOTE, label)
        else:
            text = render(comparison(summary, metrics), args.format, note=COMPARISON_NOTE)
        print(text, end="")
        return 0
    from lanebench.compare import stats
    metrics = args.metrics or stats.STAT_METRICS
    pairs = stats.paired(summary, args.baseline, metrics) if args.baseline else None  # fails before printing
    desc = stats.describe(summary, metrics, ci=args.ci)
    if args.format == "csv":  # numbers, one table: the statistics, or with --baseline the paired comparison
        print((desc if pairs is None else pairs).to_csv(index=False), end="")
        return 0
    if args.layout == "long":
        text = render(stats.long_stats_table(desc, metrics), args.format, note=stats.stats_note(args.ci, bold=False),
                      label=f"{label}-stats")
    elif args.format == "latex":  # the violation rate heads the safety table, which is always there
        text = latex_tables(lambda ms, title: stats.stats_table(desc, ms, violation=title == "safety"),
                            ["violated", *metrics], stats.stats_note(args.ci), label)
    else:
        cells, bold = stats.stats_table(desc, metrics)
        text = render(cells, args.format, bold)
    if pairs is not None:
        text += "\n" + render(stats.paired_table(pairs), args.format, note=stats.paired_note(pairs, args.baseline),
                              label=f"{label}-paired")
    print(text, end="")
    return 0


def cmd_report(args) -> int:
    from lanebench.compare.report import write_report
    print(write_report(args.dir, args.baseline, args.dest))
    return 0


def cmd_plot(args) -> int:
    from lanebench.compare import plots
    from lanebench.compare.tables import load_summary, resolve_run
    look = plots.Look(args.style, plots.width_arg(args.width) if args.width else None)
    if args.run and args.overlay:
        raise LanebenchError("--overlay: not with --run")
    if args.animate and not args.run:
        raise LanebenchError("--animate: needs --run")
    if args.overlay:
        paths = plots.plot_overlay(args.dir, load_summary(args.dir), args.overlay, args.dest, tuple(args.format), look)
    elif args.run:
        from lanebench.compare.store import run_path, summary_path
        direct = run_path(args.dir, args.run).is_file() or not summary_path(args.dir).is_file()
        run_id = args.run if direct else resolve_run(load_summary(args.dir), args.run)  # a selector needs the summary
        paths = plots.plot_run(args.dir, run_id, args.dest, tuple(args.format), look)
        if args.animate:
            paths.append(plots.animate_run(args.dir, run_id, args.dest, look=look))
    else:
        paths = plots.plot_suite(args.dir, load_summary(args.dir), args.dest, tuple(args.format), look)
    for path in paths:
        print(path)
    return 0


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"lanebench: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    warnings.showwarning = _one_line_warning  # library warnings (e.g. a damaged run skipped) as one line each
    try:
        return {"run": cmd_run, "list": cmd_list, "table": cmd_table, "plot": cmd_plot, "report": cmd_report,
                "falsify": cmd_falsify}[args.command](args)
    except LanebenchError as exc:
        print(f"lanebench: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # outside a sweep (which handles its own): nothing to keep
        print("lanebench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into head and friends
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
