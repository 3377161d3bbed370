"""``lanebench report DIR``: one Markdown file with the statistics, the figures, the provenance
of the runs and the exact command that reproduces them.

``lanebench run`` leaves DIR/invocation.json (the suite file, its SHA-256, the options that
change results) and DIR/suite.toml (a copy of the suite as run; both written by
``store.record_invocation``); the report reads both.
"""

from __future__ import annotations

import json
import os
import shlex
from collections import Counter
from pathlib import Path

import pandas as pd

from lanebench import __version__
from lanebench.compare import falsify, plots, stats
from lanebench.compare.metrics import METRIC
from lanebench.compare.store import atomic_write, how_to_trace, invocations, read_runs, stored_level
from lanebench.compare.tables import load_summary, render


def reproduce_commands(out: Path, suite_name: str, found: list[dict] | None = None) -> list[str]:
    """The ``lanebench run`` commands that reproduce the results in ``out`` (into the same folder): one per
    distinct recorded invocation, oldest first, so folders filled by several runs (``--only`` subsets,
    ``--mix``) are reproduced row by row.

    Without a recorded invocation (results written through the API, not ``lanebench run``) the suite
    is named by ``suite_name``, which ``lanebench run`` resolves for shipped suites. ``found``: the
    recorded invocations when already read (``store.invocations(out)``).
    """
    found = invocations(out) if found is None else found
    if not found:
        return [f"lanebench run {shlex.quote(suite_name)} --out {shlex.quote(str(out))}"]
    commands = []
    for info in found:
        cmd = ["lanebench", "run", info["suite"], "--out", str(out)]
        if info.get("seeds"):
            cmd += ["--seeds", str(info["seeds"])]
        for module in info.get("imports") or ():
            cmd += ["--import", module]
        if info.get("mix"):
            cmd += ["--mix"]
        if info.get("traces"):
            cmd += ["--traces", info["traces"]]
        if info.get("only"):
            cmd += ["--only", *info["only"]]
        line = " ".join(shlex.quote(c) for c in cmd)
        if line not in commands:
            commands.append(line)
    return commands


FIGURE_CAPTIONS = {
    "margin": "Lateral margin r_hw - |d| on the geometric lane over time per controller: median and "
              f"{plots.BAND[0]}-{plots.BAND[1]} % band over the runs, one panel per scenario; below 0 the robot "
              "is outside the lane.",
    "pareto": "Median control updates against median J_quad per controller, one panel per scenario; "
              "colour: violation rate (fraction of runs).",
}


def _source(record: dict) -> str:
    """The SHA-256 of the lanebench sources in a run's code fingerprint."""
    return (record.get("fingerprint") or {}).get("lanebench", {}).get("source_sha256", "none recorded")


def _citation(runs: list[dict], found: list[dict]) -> list[str]:
    """How to cite these results: lanebench version and source hash, the suite file and its SHA-256."""
    sources = Counter(map(_source, runs))
    line = (f"Results of lanebench {__version__} (sources SHA-256 `{sources.most_common(1)[0][0]}`)"
            if sources else f"Results of lanebench {__version__}")
    if found:
        suites = dict.fromkeys(f"`{Path(i['suite']).name}` (file SHA-256 `{i['suite_sha256']}`)" for i in found)
        line += f" on the suite{'s' * (len(suites) > 1)} " + ", ".join(suites)
    return [line + "; package versions and platform under Provenance, the command under Reproduce."]


def _provenance(runs: list[dict], found: list[dict]) -> list[str]:
    """Counts of statuses, commits, versions and platforms over every stored run."""
    commits, versions, platforms, statuses, suites = Counter(), Counter(), Counter(), Counter(), Counter()
    sources = Counter()
    for r in runs:
        p = r.get("provenance", {})
        commits[p.get("git_commit") or "unknown"] += 1
        sources[_source(r)] += 1
        versions[json.dumps(p.get("versions", {}), sort_keys=True)] += 1
        platforms[f"{p.get('platform')} ({p.get('machine')}), Python {p.get('python')}"] += 1
        statuses[r.get("status")] += 1
        suites[r.get("suite")] += 1
    lines = [f"- runs: {sum(statuses.values())} ({', '.join(f'{k}: {v}' for k, v in sorted(statuses.items()))})",
             f"- suites: {', '.join(f'{k} ({v})' for k, v in suites.items())}"]
    lines += [f"- git commit `{c}`: {n} runs" for c, n in commits.most_common()]
    lines += [f"- lanebench sources (SHA-256 in the code fingerprint) `{h}`: {n} runs"
              for h, n in sources.most_common()]
    for v, n in versions.most_common():
        lines.append(f"- versions ({n} runs): " + ", ".join(f"{k} {x}" for k, x in json.loads(v).items()))
    lines += [f"- platform ({n} runs): {p}" for p, n in platforms.most_common()]
    seen = {}
    for info in found:  # each suite file once, with its last start
        seen[(info["suite"], info["suite_sha256"])] = info["time_utc"]
    for (suite, digest), started in seen.items():
        lines.append(f"- suite file `{suite}`, SHA-256 `{digest}` (copy: `suites/{digest[:16]}.toml`), "
                     f"last run started {started}")
    return lines


def write_report(out: Path, baseline: str | None = None, dest: Path | None = None,
                 metrics=stats.STAT_METRICS, seed: int = stats.BOOTSTRAP_SEED) -> Path:
    """Write DIR/report.md (or ``dest``) with figures under DIR/figures; return its path.

    Two tables (safety metrics with the violation rate; the other metrics), the paired comparison
    against ``baseline`` (default: the first controller), the suite figures, provenance, commands.
    """
    out = Path(out)
    dest = Path(dest) if dest else out / "report.md"
    summary = load_summary(out)
    controllers = list(dict.fromkeys(summary["controller"]))
    baseline = baseline or controllers[0]
    stats.check_baseline(summary, baseline)
    desc = stats.describe(summary, metrics, seed=seed)
    safety = [m for m in metrics if METRIC[m].group == "safety"]

    def table(group, violation=True):
        cells, bold = stats.stats_table(desc, group, violation)
        return render(cells, "md", bold)

    others = [m for m in metrics if METRIC[m].group != "safety"]
    higher = [m for m in metrics if METRIC[m].higher_is_better]
    pairs = stats.paired(summary, baseline, metrics) if len(controllers) > 1 else pd.DataFrame()
    figures = plots.plot_suite(out, summary, out / "figures", look=plots.Look("paper"))
    rel = lambda p: Path(os.path.relpath(Path(p).resolve(), dest.parent.resolve())).as_posix()  # noqa: E731
    lines = [f"# lanebench report: {out.name}", "",
             "Per (scenario, controller): `n` runs with metrics (status ok or diverged; errored runs have none) "
             f"summarised by each cell; mean with a percentile-bootstrap {stats.CONFIDENCE:.0%} CI "
             f"({stats.BOOTSTRAP_RESAMPLES} resamples, seed {seed}); violation rate with the Wilson interval. "
             "Bold: best value of the column within its scenario (lower is better"
             f"{' except for ' + ', '.join(higher) if higher else ''}). "
             f"Timing metrics ({', '.join(m for m in metrics if METRIC[m].timing) or 'none here'}) depend on "
             "the machine and its load.", "",
             "## Safety", "", table(safety), "## Tracking, cost and resources", "", table(others, violation=False)]
    if len(pairs):
        lines += [f"## Paired comparison against `{baseline}`", "",
                  "Pairs share the initial condition, noise and disturbance. " + stats.paired_note(pairs, baseline),
                  "", render(stats.paired_table(pairs), "md")]
    runs, found = read_runs(out), invocations(out)
    lines += ["## Figures", ""]
    if not any(p.stem == "margin" for p in figures):
        bare = [r["run_id"] for r in runs if stored_level(r) == "none" and r.get("status") != "error"]
        lines += [f"No margin figure: it is drawn from stored traces and these {len(bare)} runs were stored without "
                  f"(`traces = \"none\"`); {how_to_trace(out, bare)}.", ""]
    for path in figures:
        if path.suffix == ".png":
            caption = FIGURE_CAPTIONS[path.stem]
            lines += [f"![{caption}]({rel(path)})", f"*{caption}* ([PDF]({rel(path.with_suffix('.pdf'))}))", ""]
    for folder in (out, out / "falsify"):  # `lanebench falsify` writes into DIR/falsify by default
        lines += falsify.report_lines(folder, dest.parent)
    lines += ["## How to cite", "", *_citation(runs, found), "", "## Provenance", "", *_provenance(runs, found), "",
              "## Reproduce", "", "```sh", *reproduce_commands(out, str(summary["suite"].iloc[0]), found),
              f"lanebench report {shlex.quote(str(out))} --baseline {shlex.quote(baseline)}",
              "```", "",
              "Run results depend only on the suite (its runs' seeds derive from the suite seed and each run's "
              "index), not on `--jobs` or `--dask`; timing metrics are the exception.", ""]
    atomic_write(dest, "\n".join(lines).encode())
    return dest
