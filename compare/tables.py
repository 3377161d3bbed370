"""Comparison tables: one row per (scenario, controller), medians over seeds.

Markdown and LaTeX are formatted here (a few lines, no extra dependency); CSV via pandas.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from lanebench.compare.metrics import METRIC, SUMMARY_METRICS
from lanebench.compare.store import ID_COLUMNS, read_runs, summary_path
from lanebench.plants.errors import LanebenchError, UnknownNameError

DEFAULT_METRICS = ("violated", "time_outside", "max_excursion", "min_margin", "rms_pos", "J_quad", "J_paper",
                   "updates", "reduction_pct", "compute_p50_ms", "compute_total_s")
FORMATS = ("md", "csv", "latex")
TAINTED = " †"  # appended to the cells of a row that summarises errored or diverged runs (stats.stats_table)
COMPARISON_NOTE = ("Cells: medians over the seeds (runs with status ok or diverged) of each (scenario, controller); "
                   "violation rate: the fraction of those runs that left the lane; runs: all runs; failed: runs "
                   "whose status is not ok.")


def load_summary(out: Path) -> pd.DataFrame:
    path = summary_path(out)
    if not path.is_file():
        raise LanebenchError(f"{path}: no summary.csv (is {out} a lanebench results folder?)")
    try:
        summary = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise LanebenchError(f"{path}: not a lanebench summary ({reason}); rerun `lanebench run` to rebuild it") from None
    missing = [c for c in ID_COLUMNS if c not in summary.columns]
    if missing:
        raise LanebenchError(f"{path}: not a lanebench summary (no column {missing[0]!r}); "
                             "rerun `lanebench run` to rebuild it")
    return summary


def load_results(out: Path) -> pd.DataFrame:
    """A results folder as a DataFrame, one row per run: summary.csv's columns (run_id, suite, scenario,
    controller, seed, status, the metrics) plus each run's ``case``, ``replicate`` and drawn sweep values
    ``draw.<axis>`` (a drawn reference as its JSON text). ``stats.describe`` and ``stats.paired`` take it."""
    summary = load_summary(out)
    extra = [{"run_id": r["run_id"], "case": r.get("case", 0), "replicate": r.get("replicate", 0),
              **{f"draw.{axis}": json.dumps(v, sort_keys=True) if isinstance(v, dict) else v
                 for axis, v in r.get("draw", {}).items()}} for r in read_runs(out)]
    if not extra:
        return summary
    return summary.merge(pd.DataFrame(extra), on="run_id", how="left")


def numeric(col: pd.Series) -> np.ndarray:
    """A summary column as floats (True/False -> 1/0, "inf" -> inf, blanks -> NaN)."""
    return pd.to_numeric(col.replace({True: 1.0, False: 0.0, "True": 1.0, "False": 0.0}),
                         errors="coerce").to_numpy(dtype=float)


GROUPS = (("safety", ("safety",)), ("tracking and cost", ("tracking", "cost")),
          ("resources", ("resources", "actuators", "run")))  # the LaTeX tables a wide table is split into


def metric_groups(metrics) -> list[tuple[str, list[str]]]:
    """``metrics`` split by METRICS' group into the non-empty (title, metrics) of GROUPS, in order."""
    return [(title, ms) for title, groups in GROUPS
            if (ms := [m for m in metrics if METRIC[m].group in groups])]


def latex_tables(make, metrics, caption: str, label: str) -> str:
    """A wide table as one LaTeX table per metric group (``metric_groups``), so each fits the text width:
    ``make(group_metrics, title) -> (cells, bold or None)``; captions "<Title>. <caption>", labels
    ``<label>-<title>``."""
    parts = []
    for title, ms in metric_groups(metrics):
        cells, bold = make(ms, title)
        parts.append(render(cells, "latex", bold, note=f"{title.capitalize()}. {caption}", label=f"{label}-{title}"))
    return "\n".join(parts)


ID_TABLE_COLUMNS = ("scenario", "controller", "seed", "status", "run_id")


def run_table(summary: pd.DataFrame) -> pd.DataFrame:
    """One row per run: scenario, controller, seed, status and run id (``table --ids``)."""
    return summary.loc[:, list(ID_TABLE_COLUMNS)].reset_index(drop=True)


def resolve_run(summary: pd.DataFrame, selector: str) -> str:
    """The run id a ``--run`` selector names: a run id, or ``CONTROLLER[/SCENARIO][@SEED]`` matching
    exactly one run of the summary. LanebenchError when it matches none or several (listing them)."""
    if selector in set(summary["run_id"]):
        return selector
    rest, _, seed = selector.partition("@")
    controller, _, scenario = rest.partition("/")
    rows = summary[summary["controller"] == controller]
    if scenario:
        rows = rows[rows["scenario"] == scenario]
    if seed:
        try:
            rows = rows[rows["seed"] == int(seed)]
        except ValueError:
            raise LanebenchError(f"--run: seed {seed!r} in {selector!r} is not an integer") from None
    if len(rows) == 1:
        return str(rows["run_id"].iloc[0])
    if rows.empty:
        raise LanebenchError(f"--run: no run matches {selector!r} (a run id or CONTROLLER[/SCENARIO][@SEED]; "
                             f"controllers: {', '.join(dict.fromkeys(summary['controller']))}; "
                             "`lanebench table DIR --ids` lists the runs)")
    shown = ", ".join(f"{r.controller}/{r.scenario}@{r.seed} {r.run_id}" for r in rows.head(6).itertuples())
    raise LanebenchError(f"--run: {selector!r} matches {len(rows)} runs ({shown}{' ...' if len(rows) > 6 else ''}); "
                         "add /SCENARIO and @SEED, or give the run id")


def check_metrics(summary: pd.DataFrame, metrics) -> None:
    """Raise UnknownNameError (a LanebenchError) naming the first metric that is not a summary column."""
    unknown = [m for m in metrics if m not in summary.columns]
    if unknown:
        raise UnknownNameError("metric", unknown[0], list(SUMMARY_METRICS))


def comparison(summary: pd.DataFrame, metrics=DEFAULT_METRICS) -> pd.DataFrame:
    """Median of each metric over the ok and diverged runs of each (scenario, controller), in first-seen order.

    A rate metric (``violated``) becomes the fraction of runs; ``runs`` counts all runs and
    ``failed`` those whose status is not ok.
    """
    check_metrics(summary, metrics)
    rows = []
    for (scenario, controller), group in summary.groupby(["scenario", "controller"], sort=False):
        done = group[group["status"] != "error"]
        row = {"scenario": scenario, "controller": controller, "runs": len(group),
               "failed": int((group["status"] != "ok").sum())}
        for m in metrics:
            col = pd.Series(numeric(done[m]))
            row[m] = col.mean() if METRIC[m].rate else col.median()
        rows.append(row)
    return pd.DataFrame(rows)


def format_cell(value) -> str:
    """A table cell: '–' for NaN, integers without decimals, 4 significant digits otherwise."""
    if isinstance(value, str):
        return value
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if isinstance(value, (int,)) or (isinstance(value, float) and value.is_integer() and abs(value) < 1e9):
        return f"{int(value)}"
    return f"{value:.4g}"


LATEX_SPECIALS = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}
LATEX_PREAMBLE = r"\usepackage{booktabs,graphicx}"  # what the LaTeX tables need
_NUMBERS = re.compile(r"[-+0-9.eE\[\], inf–]+")  # a cell of numbers: a value, or a value [lo, hi]


def latex_escape(text: str) -> str:
    """``text`` with every LaTeX special (``\\ & % $ # _ { } ~ ^``) escaped, in one pass."""
    return re.sub(r"[\\&%$#_{}~^]", lambda m: LATEX_SPECIALS[m.group()], text)


def latex_cell(text: str) -> str:
    """A cell in LaTeX: escaped; in a cell of numbers a minus sign as $-$ (not a hyphen), inf as $\\infty$,
    no value (–) as -- and a trailing dagger as \\dag."""
    if text.endswith(TAINTED):  # the row holds errored or diverged runs
        return latex_cell(text[:-len(TAINTED)]) + r"~\dag"
    if not _NUMBERS.fullmatch(text):
        return latex_escape(text)
    text = re.sub(r"(?<![\w.])(-?)inf\b", lambda m: f"${m.group(1)}\\infty$", text)
    text = re.sub(r"(?<![\w.$])-(?=[\d.])", "$-$", text)  # not the exponent's minus in 1e-05
    return text.replace("–", "--")


def latex_label(text: str) -> str:
    """A \\label key: letters, digits, ``:`` and ``-`` only."""
    return re.sub(r"[^A-Za-z0-9:-]+", "-", text).strip("-")


def render(table: pd.DataFrame, fmt: str = "md", bold: pd.DataFrame | None = None, note: str = "",
           label: str = "tab:lanebench") -> str:
    """The table as Markdown, CSV or LaTeX text; ``bold`` (same shape, bool) marks cells in bold
    (Markdown ``**x**``, LaTeX ``\\textbf{x}``; ignored for CSV); ``note`` (what the cells are) a line under
    the Markdown table and the LaTeX caption (CSV stays one table of values).

    LaTeX: a complete ``table`` float (``\\caption``, ``\\label{label}``) holding a booktabs tabular in a
    ``\\resizebox`` that scales it down only when it is wider than ``\\linewidth`` (never up); needs
    ``LATEX_PREAMBLE``. Split wide tables first (``latex_tables``)."""
    if fmt == "csv":
        return table.to_csv(index=False)
    header = [METRIC[c].header if c in METRIC else c for c in table.columns]
    body = [[format_cell(v) for v in row] for row in table.itertuples(index=False)]
    marks = bold.to_numpy(dtype=bool) if bold is not None else None
    if fmt == "md":
        if marks is not None:
            body = [[f"**{c}**" if marks[i, j] else c for j, c in enumerate(r)] for i, r in enumerate(body)]
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in body]
        lines += ["", note] if note else []
        return "\n".join(lines) + "\n"
    if fmt == "latex":
        body = [[latex_cell(c) for c in r] for r in body]
        if marks is not None:
            body = [[rf"\textbf{{{c}}}" if marks[i, j] else c for j, c in enumerate(r)] for i, r in enumerate(body)]
        lines = [f"% needs {LATEX_PREAMBLE}", r"\begin{table}[tbp]", r"\centering",
                 rf"\caption{{{latex_escape(note)}}}", rf"\label{{{latex_label(label)}}}",
                 r"\resizebox{\ifdim\width>\linewidth\linewidth\else\width\fi}{!}{%",
                 r"\begin{tabular}{ll" + "r" * (len(header) - 2) + "}", r"\toprule",
                 " & ".join(latex_escape(h) for h in header) + r" \\", r"\midrule"]
        lines += [" & ".join(r) + r" \\" for r in body]
        lines += [r"\bottomrule", r"\end{tabular}}", r"\end{table}"]
        return "\n".join(lines) + "\n"
    raise LanebenchError(f"unknown table format {fmt!r}; known: {', '.join(FORMATS)}")
