"""The ``lanebench`` command line: run suites, list what is available, print tables.

Bad input exits with status 2 and one line naming the file, the field and the value.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from plants.errors import LanebenchError

DEFAULT_SUITE = "paper"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="lanebench", description="Compare safe lane-following controllers "
                                "for a unicycle robot on one shared plant, lane and reference.")
    sub = p.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run a suite and print its comparison table")
    run.add_argument("suite", nargs="?", default=DEFAULT_SUITE,
                     help=f"a shipped suite name or a .toml file (default: {DEFAULT_SUITE})")
    run.add_argument("--out", type=Path, help="results folder (default: ./lanebench-results/<suite name>)")
    run.add_argument("--jobs", type=int, help="worker processes (default: all cores)")
    run.add_argument("--only", nargs="+", metavar="ID", help="run only these controller, scenario or run ids")
    run.add_argument("--seeds", type=int, metavar="N", help="override the suite's seeds with 0..N-1")
    run.add_argument("--fresh", action="store_true", help="ignore earlier results in the folder")

    sub.add_parser("list", help="controllers (with source and status), references and shipped suites")

    table = sub.add_parser("table", help="print the comparison table of a results folder")
    table.add_argument("dir", type=Path)
    table.add_argument("--format", choices=("md", "csv", "latex"), default="md")
    table.add_argument("--metrics", nargs="+", metavar="NAME", help="columns (default: the main ones)")
    return p


def _progress():
    from tqdm import tqdm
    bar = tqdm(total=0, unit="run", file=sys.stderr, disable=None, dynamic_ncols=True)

    def update(done: int, total: int) -> None:
        bar.total = total
        bar.n = done
        bar.refresh()
    return bar, update


def cmd_run(args) -> int:
    from compare.runner import run_suite
    from compare.suite import load_suite
    from compare.tables import comparison, render
    import pandas as pd
    from compare.store import summary_row

    if args.jobs is not None and args.jobs < 1:
        raise LanebenchError(f"--jobs: must be at least 1, got {args.jobs}")
    if args.seeds is not None and args.seeds < 1:
        raise LanebenchError(f"--seeds: must be at least 1, got {args.seeds}")
    suite = load_suite(args.suite, seeds=args.seeds)
    out = args.out or Path("lanebench-results") / suite.name
    bar, update = _progress()
    try:
        records = run_suite(suite, out, jobs=args.jobs, only=args.only, fresh=args.fresh, progress=update)
    except KeyboardInterrupt:
        bar.close()
        print(f"lanebench: interrupted; finished runs are kept in {out} (rerun to continue)", file=sys.stderr)
        return 130
    bar.close()
    summary = pd.DataFrame([summary_row(r) for r in records])
    print(render(comparison(summary)), end="")
    failed = [r for r in records if r["status"] != "ok"]
    for r in failed:
        last = r["message"].strip().splitlines()[-1] if r["message"].strip() else ""
        print(f"lanebench: run {r['run_id']} ({r['scenario_id']} / {r['controller_id']} / seed {r['seed']}): "
              f"{r['status']}: {last}", file=sys.stderr)
    print(f"results: {out}", file=sys.stderr)
    return 0


def cmd_list(args) -> int:
    import controllers
    from compare.suite import shipped_suites
    from plants import REFERENCES
    from dataclasses import fields

    print("controllers:")
    for name, entry in sorted(controllers.available(check=True).items()):
        print(f"  {name:<16} {entry.source:<24} {entry.status}")
    print("references:")
    for kind, cls in REFERENCES.items():
        params = ", ".join(f"{f.name}={f.default}" for f in fields(cls))
        print(f"  {kind:<16} {params}")
    print("suites:")
    for name, path in sorted(shipped_suites().items()):
        print(f"  {name:<16} {path}")
    return 0


def cmd_table(args) -> int:
    from compare.tables import DEFAULT_METRICS, comparison, load_summary, render
    print(render(comparison(load_summary(args.dir), args.metrics or DEFAULT_METRICS), args.format), end="")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return {"run": cmd_run, "list": cmd_list, "table": cmd_table}[args.command](args)
    except LanebenchError as exc:
        print(f"lanebench: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into head and friends
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
