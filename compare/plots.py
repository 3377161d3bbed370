"""Figures (matplotlib, Agg): the paper's Figs. 2-4 for one run, margin and Pareto plots for a suite.

One run (reads DIR/runs/<id>.json and DIR/traces/<id>.npz):
  trajectory  Fig. 2: the path in the plane, the reference centreline and both lane
              boundaries (the centreline offset by +-r_hw along its normal); the stretches outside
              the geometric lane in red, the largest excursion marked; the legend below the axes.
  states      Fig. 3: x, y, theta and their references over time.
  events      Fig. 4: cumulative number of control updates and the inter-event intervals.
  inputs      v(t) and w(t) as applied (held, clipped to the box) against the actuator box; the steps
              whose command the box clipped are marked.
  overlay     every controller's path for one scenario and seed in one lane (``plot --overlay``).
  animation   one run's trajectory figure with the robot moving along its path (``plot --animate``, GIF).
A suite (reads DIR/summary.csv and the traces):
  margin      lateral margin r_hw - |d| (geometric lane) over time per controller: median and
              the 10-90 % band over the runs, one panel per scenario; the axis is clipped at
              -CLIP_HALF_WIDTHS r_hw with a note naming the curves below it.
  pareto      median updates vs median J_quad per (scenario, controller), coloured by violation rate
              (cividis: colour-blind safe, monotone in grey), labels placed clear of each other.
Each figure is written as PNG and PDF; the functions return the paths written. Every file is saved
under the shipped style styles/lanebench.mplstyle (TrueType fonts in PDF/PS, never Type 3). A ``Look``
picks the style (styles/default.mplstyle or styles/paper.mplstyle: 8 pt text, single column 3.5 in or
double 7.16 in wide, no titles: the caption says what a figure shows) and the width.
"""

from __future__ import annotations

import json
import math
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: files only, never a window
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from lanebench.compare.metrics import METRIC  # noqa: E402
from lanebench.compare.tables import numeric  # noqa: E402
from lanebench.compare.store import (DamagedRunError, NoTraceError, how_to_trace, load_trace, read_record,  # noqa: E402
                                     run_ids, run_path, sample_steps, stored_level, update_flags)
from lanebench.plants import Scenario  # noqa: E402
from lanebench.plants.errors import LanebenchError  # noqa: E402

FORMATS = ("png", "pdf")
BOUNDARY_POINTS = 2000  # samples of the centreline and its boundaries
MARGIN_POINTS = 400  # time samples of the margin curves (traces are decimated to this)
BAND = (10, 90)  # percentiles of the margin band
CLIP_HALF_WIDTHS = 1.0  # the margin axis ends r_hw below zero (|d| = 2 r_hw); lower curves are noted
PARETO_CMAP = "cividis"
LABEL_OFFSETS = ((5, 4), (5, -4), (-5, 4), (-5, -4), (0, 9), (0, -9), (12, 0), (-12, 0), (14, 14), (-14, -14))
STYLES = Path(__file__).parent / "styles"
BASE_STYLE = STYLES / "lanebench.mplstyle"
STYLE_NAMES = ("default", "paper")
WIDTHS = {"single": 3.5, "double": 7.16}  # [in] a two-column page's column and text width


@dataclass(frozen=True)
class Look:
    """How figures look: ``style`` (default or paper) and ``width`` [in] (None: the figure's own for
    default; single column, or double for figures with panels side by side, for paper)."""

    style: str = "default"
    width: float | None = None

    def __post_init__(self):
        if self.style not in STYLE_NAMES:
            raise LanebenchError(f"--style: {self.style!r} is not one of {', '.join(STYLE_NAMES)}")
        if self.width is not None and not (self.width > 0 and np.isfinite(self.width)):
            raise LanebenchError(f"--width: must be a positive number of inches, got {self.width}")

    @property
    def paper(self) -> bool:
        return self.style == "paper"

    @contextmanager
    def context(self):
        """The base style and this style, for making and saving figures."""
        with plt.style.context([BASE_STYLE, STYLES / f"{self.style}.mplstyle"]):
            yield

    def figsize(self, width: float, height: float, across: int = 1) -> tuple[float, float]:
        """The figure size [in] for a figure designed at width x height, ``across`` panels side by side;
        a changed width keeps the aspect ratio."""
        w = self.width or ((WIDTHS["single"] if across == 1 else WIDTHS["double"]) if self.paper else width)
        return w, height * w / width

    def title(self, ax, text: str, panel: bool = False) -> None:
        """A title (default style); in paper style none, or a small label in the corner for one of
        several panels (``panel``) so they stay apart."""
        if not self.paper:
            ax.set_title(text)
        elif panel:
            ax.text(0.01, 0.98, text, transform=ax.transAxes, va="top", ha="left", fontsize="small")


def width_arg(text: str) -> float:
    """--width: ``single``, ``double`` or inches."""
    if text in WIDTHS:
        return WIDTHS[text]
    try:
        return float(text)
    except ValueError:
        raise LanebenchError(f"--width: {text!r} is not single, double or a number of inches") from None


def load_run(out: Path, run_id: str) -> tuple[dict, dict[str, np.ndarray]]:
    """The record and the trace arrays of one stored run."""
    path = run_path(out, run_id)
    if not path.is_file():
        known = run_ids(out)
        hint = f"; known: {', '.join(known[:8])}{' ...' if len(known) > 8 else ''}" if known else ""
        raise LanebenchError(f"--run: no run {run_id!r} in {out}{hint}")
    record = read_record(out, run_id)
    if record is None:
        raise DamagedRunError(f"run {run_id}: damaged run record {path} (not a UTF-8 JSON object)")
    return record, load_trace(out, run_id, record)  # NoTraceError for a run stored without one


def save(fig, stem: Path, formats=FORMATS) -> list[Path]:
    """Write ``fig`` as stem.<fmt> for each format, close it, return the paths."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    with plt.style.context(BASE_STYLE):  # font embedding is read when the file is written
        for fmt in formats:
            path = stem.with_suffix(f".{fmt}")
            fig.savefig(path, bbox_inches="tight")
            paths.append(path)
    plt.close(fig)
    return paths


def _title(record: dict) -> str:
    return f"{record['scenario_id']} / {record['controller_id']} / seed {record['seed']}"


def lane_boundaries(reference, half_width: float, s: np.ndarray):
    """Centreline c(s) and the two boundaries c(s) +- r_hw n(s), each (len(s), 2) [m]."""
    c, tan = reference.path_frames(s)
    normal = np.column_stack([-tan[:, 1], tan[:, 0]])
    return c, c + half_width * normal, c - half_width * normal


def outside_mask(margins: np.ndarray) -> np.ndarray:
    """Samples drawn as outside the lane: those with margin < 0 and their neighbours, so each stretch is
    a line from the sample before the boundary crossing to the one after it (a lone sample outside too)."""
    out = margins < 0
    grown = out.copy()
    grown[1:] |= out[:-1]
    grown[:-1] |= out[1:]
    return grown


def _lane_axes(scenario: Scenario, t_end: float, look: Look):
    """A figure with the reference centreline and both lane boundaries drawn up to t_end [s]."""
    ref = scenario.reference
    span = min(t_end, ref.period) if ref.closed else t_end
    s = np.linspace(0.0, span if span > 0 else ref.period, BOUNDARY_POINTS)
    c, left, right = lane_boundaries(ref, scenario.lane_half_width, s)
    fig, ax = plt.subplots(figsize=look.figsize(5.5, 5), layout="constrained")
    ax.plot(c[:, 0], c[:, 1], "--", color="0.5", lw=1, label="reference (centreline)")
    ax.plot(left[:, 0], left[:, 1], "k-", lw=1.2, label=f"lane boundary (r_hw = {scenario.lane_half_width:g} m)")
    ax.plot(right[:, 0], right[:, 1], "k-", lw=1.2)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    return fig, ax


def _path(ax, scenario: Scenario, t: np.ndarray, x: np.ndarray, color: str, name: str, outside_color: str,
          prefix: str = ""):
    """The path x (n, 3) sampled at times t (n,) [s], its start, and (when it leaves the lane) the stretches
    outside in ``outside_color`` and the largest excursion marked; gids ``<prefix>outside``,
    ``<prefix>max_excursion``. The time outside sums the sample intervals that start outside (every step of
    a full trace: the metric's rectangle rule)."""
    ax.plot(x[:, 0], x[:, 1], color=color, lw=1.4, label=name, gid=f"{prefix}path")
    ax.plot(x[0, 0], x[0, 1], "o", color=color, mfc="white", ms=5, label=None if prefix else "start")
    margins = scenario.lane.margins(x)
    if (margins < 0).any():
        shown = np.where(outside_mask(margins)[:, None], x[:, :2], np.nan)
        ax.plot(shown[:, 0], shown[:, 1], color=outside_color, lw=2.6, solid_capstyle="round", gid=f"{prefix}outside",
                label=f"{prefix}outside the lane ({np.diff(t)[margins[:-1] < 0].sum():.3g} s)")
        k = int(np.argmin(margins))
        ax.plot(x[k, 0], x[k, 1], "X", color=outside_color, mec="k", mew=0.6, ms=8, gid=f"{prefix}max_excursion",
                label=f"{prefix}max excursion {-margins[k] * 100:.3g} cm (t = {t[k]:.3g} s)")


def _t_end(trace: dict, scenario: Scenario) -> float:
    return float(trace["t"][-1]) if len(trace["t"]) > 1 else scenario.horizon


def trajectory_figure(record: dict, trace: dict, look: Look = Look()):
    """Fig. 2: the robot's path in the lane, the stretches outside it (geometric lane) highlighted."""
    scenario = Scenario.from_spec(record["scenario"])
    fig, ax = _lane_axes(scenario, _t_end(trace, scenario), look)
    _path(ax, scenario, trace["t"], trace["x"], "C0", "robot", "C3")
    look.title(ax, _title(record))
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=2)  # never over the path
    return fig


def overlay_figure(out: Path, summary: pd.DataFrame, scenario_id: str, seed: int, look: Look = Look()):
    """Every controller's path for one scenario and seed in one lane (the same initial state, noise and
    disturbance); a path's stretches outside the lane thick in its own colour, its largest excursion marked."""
    rows = summary[(summary["scenario"] == scenario_id) & (summary["seed"] == seed) & (summary["status"] != "error")]
    if rows.empty:
        raise LanebenchError(f"--overlay: no finished run of scenario {scenario_id!r} with seed {seed} in {out}")
    if rows["controller"].duplicated().any():
        raise LanebenchError(f"--overlay: scenario {scenario_id!r} seed {seed} has several runs per controller "
                             "(sweep cases); pick runs with plot --run")
    loaded, missing = [], []
    for rid in rows["run_id"]:
        try:
            loaded.append(load_run(out, rid))
        except NoTraceError:
            missing.append(rid)
    if missing:
        note = (f"--overlay: {len(missing)} of the {len(rows)} runs of {scenario_id!r} seed {seed} have no stored "
                f"trace ({', '.join(rows.loc[rows['run_id'].isin(missing), 'controller'])}); {how_to_trace(out, missing)}")
        if not loaded:
            raise NoTraceError(note)
        warnings.warn(note + "; the overlay shows the others", stacklevel=2)
    scenario = Scenario.from_spec(loaded[0][0]["scenario"])
    fig, ax = _lane_axes(scenario, max(_t_end(tr, scenario) for _, tr in loaded), look)
    for i, (record, trace) in enumerate(loaded):
        _path(ax, Scenario.from_spec(record["scenario"]), trace["t"], trace["x"], f"C{i}", record["controller_id"],
              f"C{i}", prefix=f"{record['controller_id']}: ")
    look.title(ax, f"{scenario_id} / seed {seed}")
    fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center", ncol=2)
    return fig


def states_figure(record: dict, trace: dict, look: Look = Look()):
    """Fig. 3: the states and their references over time."""
    t, x, xr = trace["t"], trace["x"], trace["x_ref"]
    fig, axes = plt.subplots(3, 1, figsize=look.figsize(6, 6), sharex=True)
    for i, (ax, label) in enumerate(zip(axes, ("x [m]", "y [m]", "θ [rad]"))):
        ax.plot(t, x[:, i], color="C0", lw=1.2, label="robot")
        ax.plot(t, xr[:, i], "--", color="C1", lw=1.2, label="reference")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best")
    look.title(axes[0], _title(record))
    axes[-1].set_xlabel("t [s]")
    return fig


def events_figure(record: dict, trace: dict, look: Look = Look()):
    """Fig. 4: (a) cumulative number of control updates, (b) inter-event intervals (exact from the update
    flags of every step, which full and decimated traces both keep)."""
    updated = update_flags(trace)
    steps = len(updated)
    t = np.arange(steps) * float(record["scenario"]["dt"])  # the engine's step times
    t_upd = t[updated]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=look.figsize(6, 5), sharex=True)
    top.step(t, np.cumsum(updated), where="post", color="C0", lw=1.2,
             label=f"{int(updated.sum())} updates of {steps} steps")
    top.set_ylabel("cumulative updates")
    top.legend(loc="upper left")
    look.title(top, _title(record))
    gaps = np.diff(t_upd)
    if len(gaps):
        bottom.plot(t_upd[1:], gaps, ".", color="C0", ms=3)
        bottom.set_ylim(0.0, 1.1 * gaps.max())
    bottom.set_ylabel("inter-event interval [s]")
    bottom.set_xlabel("t [s]")
    for ax in (top, bottom):
        ax.grid(alpha=0.3)
    return fig


def inputs_figure(record: dict, trace: dict, look: Look = Look()):
    """v(t), w(t) applied (zero-order hold) against the actuator box (eq. 13); clipped steps marked (of a
    decimated trace: the stored samples, each held until the next)."""
    lim = Scenario.from_spec(record["scenario"]).limits
    t, u, u_cmd = trace["t"], trace["u"], trace["u_cmd"]
    steps = len(u)  # the samples before the last state: t[:steps]
    of = "stored samples" if "step" in trace else "steps"
    fig, axes = plt.subplots(2, 1, figsize=look.figsize(6, 4.5), sharex=True)
    for i, (ax, label, lo, hi) in enumerate(zip(axes, ("v [m/s]", "ω [rad/s]"), (lim.v_min, lim.w_min),
                                                (lim.v_max, lim.w_max))):
        ax.step(t[:steps], u[:, i], where="post", color="C0", lw=1.0, label="applied")
        for bound, name in ((lo, "actuator box"), (hi, None)):
            ax.axhline(bound, color="k", ls="--", lw=0.8, gid="limit", label=name)
        clipped = u_cmd[:, i] != u[:, i]
        if clipped.any():
            ax.plot(t[:steps][clipped], u[clipped, i], "|", color="C3", ms=6, gid="saturated",
                    label=f"clipped by the box ({clipped.mean():.1%} of {of})")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize="small")
    look.title(axes[0], _title(record))
    axes[-1].set_xlabel("t [s]")
    return fig


RUN_FIGURES = {"trajectory": trajectory_figure, "states": states_figure, "events": events_figure,
               "inputs": inputs_figure}


def plot_run(out: Path, run_id: str, dest: Path | None = None, formats=FORMATS, look: Look = Look()) -> list[Path]:
    """Figs. 2-4 of one run into ``dest`` (default DIR/figures/<run_id>/)."""
    record, trace = load_run(out, run_id)
    dest = Path(dest) if dest else Path(out) / "figures" / run_id
    paths = []
    with look.context():
        for name, make in RUN_FIGURES.items():
            paths += save(make(record, trace, look), dest / name, formats)
    return paths


ANIMATION_FRAMES = 100
ANIMATION_FPS = 20


def animate_run(out: Path, run_id: str, dest: Path | None = None, frames: int = ANIMATION_FRAMES,
                look: Look = Look()) -> Path:
    """The trajectory figure of one run with the robot (a dot and its path so far) moving along it, as
    ``frames`` evenly spaced samples at ANIMATION_FPS into dest/trajectory.gif (Pillow)."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    record, trace = load_run(out, run_id)
    dest = Path(dest) if dest else Path(out) / "figures" / run_id
    dest.mkdir(parents=True, exist_ok=True)
    path = dest / "trajectory.gif"
    x = trace["x"]
    ks = np.unique(np.linspace(0, len(x) - 1, frames).round().astype(int))
    with look.context():
        fig = trajectory_figure(record, trace, look)
        ax = fig.axes[0]
        trail, = ax.plot([], [], color="C1", lw=2.0, gid="trail")
        robot, = ax.plot([], [], "o", color="C1", mec="k", ms=6, gid="robot")

        def frame(k):
            trail.set_data(x[:k + 1, 0], x[:k + 1, 1])
            robot.set_data([x[k, 0]], [x[k, 1]])
            return trail, robot

        FuncAnimation(fig, frame, frames=ks, blit=False).save(path, writer=PillowWriter(fps=ANIMATION_FPS))
    plt.close(fig)
    return path


def plot_overlay(out: Path, summary: pd.DataFrame, selector: str, dest: Path | None = None, formats=FORMATS,
                 look: Look = Look()) -> list[Path]:
    """The overlay of ``SCENARIO[@SEED]`` (default: the scenario's first seed) into ``dest`` (default
    DIR/figures/) as overlay_<scenario>_seed<seed>."""
    scenario_id, _, seed_text = selector.partition("@")
    seeds = summary.loc[summary["scenario"] == scenario_id, "seed"]
    if seeds.empty:
        raise LanebenchError(f"--overlay: no scenario {scenario_id!r} in {out}; known: "
                             f"{', '.join(dict.fromkeys(summary['scenario']))}")
    try:
        seed = int(seed_text) if seed_text else int(seeds.iloc[0])
    except ValueError:
        raise LanebenchError(f"--overlay: seed {seed_text!r} in {selector!r} is not an integer") from None
    dest = Path(dest) if dest else Path(out) / "figures"
    with look.context():
        return save(overlay_figure(out, summary, scenario_id, seed, look), dest / f"overlay_{scenario_id}_seed{seed}",
                    formats)


def margin_curves(out: Path, summary: pd.DataFrame) -> tuple[dict[tuple[str, str], tuple[np.ndarray, np.ndarray]],
                                                            list[str]]:
    """(scenario, controller) -> (t (MARGIN_POINTS,), margins (runs, MARGIN_POINTS)) [s, m], and the ids of
    the runs left out because they have no stored trace.

    Traces are read one at a time and decimated, so memory grows with runs x MARGIN_POINTS only; each
    grid time takes the last stored sample at or before it (of a full trace: its step).
    Runs that ended early are padded with NaN after their last sample.
    """
    curves: dict[tuple[str, str], tuple[np.ndarray, list]] = {}
    scenarios: dict[str, object] = {}
    missing = []
    for row in summary[summary["status"] != "error"].itertuples(index=False):
        key = (row.scenario, row.controller)
        record = read_record(out, row.run_id)
        if record is None:
            continue
        if record and stored_level(record) == "none":  # no trace to load (load_trace would say so)
            missing.append(row.run_id)
            continue
        try:
            tr = load_trace(out, row.run_id, record)
        except DamagedRunError as exc:  # named and left out of the curves
            warnings.warn(str(exc), stacklevel=2)
            continue
        spec = json.dumps(record["scenario"], sort_keys=True)
        if spec not in scenarios:
            scenarios[spec] = Scenario.from_spec(record["scenario"])
        scenario = scenarios[spec]
        if key not in curves:
            curves[key] = (np.linspace(0.0, scenario.horizon, MARGIN_POINTS), [])
        grid, rows = curves[key]
        steps = np.round(grid / scenario.dt).astype(int)
        k = np.maximum(np.searchsorted(sample_steps(tr), steps, side="right") - 1, 0)
        margin = scenario.lane.margins(tr["x"][k])
        margin[grid > tr["t"][-1] + 0.5 * scenario.dt] = np.nan
        rows.append(margin)
    return {key: (grid, np.array(rows)) for key, (grid, rows) in curves.items()}, missing


def clip_margin_axis(ax, lowest: dict[str, float], half_width: float) -> list[str]:
    """Clip the margin axis at -CLIP_HALF_WIDTHS r_hw when a curve goes below it (one diverging run must not
    flatten the others onto a line) and note those curves with their minimum; return their names."""
    bottom = -CLIP_HALF_WIDTHS * half_width
    below = {name: v for name, v in lowest.items() if v < bottom}
    if below:
        ax.set_ylim(bottom=bottom, top=1.1 * half_width)
        note = "off scale: " + ", ".join(f"{name} (min {v:.3g} m)" for name, v in below.items())
        ax.text(0.01, 0.02, note, transform=ax.transAxes, ha="left", va="bottom", fontsize="small",
                bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8}, gid="off_scale")
    return list(below)


def _half_widths(out: Path, summary: pd.DataFrame) -> dict[str, float]:
    """scenario -> r_hw [m], from one stored record per scenario."""
    widths = {}
    for row in summary[summary["status"] != "error"].drop_duplicates("scenario").itertuples(index=False):
        widths[row.scenario] = float(json.loads(run_path(out, row.run_id).read_text())["scenario"]["lane_half_width"])
    return widths


def margin_figure(out: Path, summary: pd.DataFrame, look: Look = Look()):
    """Lateral margin over time per controller: median and 10-90 % band, one panel per scenario; runs without
    a stored trace are left out with one warning naming them (NoTraceError when no run has one)."""
    curves, missing = margin_curves(out, summary)
    if missing:
        note = (f"{len(missing)} run{'s' * (len(missing) != 1)} of {out} ha{'ve' if len(missing) != 1 else 's'} no "
                f"stored trace ({', '.join(missing[:3])}{' ...' if len(missing) > 3 else ''}); {how_to_trace(out, missing)}")
        if not curves:
            raise NoTraceError(f"margin figure not drawn: {note}")
        warnings.warn(f"margin figure: left out {note}", stacklevel=2)
    half_widths = _half_widths(out, summary)
    scenarios = list(dict.fromkeys(k[0] for k in curves))
    if not scenarios:
        raise LanebenchError(f"{out}: no stored traces to plot")
    controllers_ = list(dict.fromkeys(k[1] for k in curves))
    fig, axes = plt.subplots(len(scenarios), 1, figsize=look.figsize(7, 2.8 * len(scenarios)), squeeze=False,
                             layout="constrained")
    for ax, scenario in zip(axes[:, 0], scenarios):
        lowest = {}
        for i, controller in enumerate(controllers_):
            if (scenario, controller) not in curves:
                continue
            t, m = curves[scenario, controller]
            with warnings.catch_warnings():  # all-NaN columns after runs that ended early
                warnings.simplefilter("ignore", RuntimeWarning)
                med = np.nanmedian(m, axis=0)
                lo, hi = np.nanpercentile(m, BAND, axis=0)
            ax.plot(t, med, color=f"C{i}", lw=1.3, label=f"{controller} (n = {len(m)})")
            ax.fill_between(t, lo, hi, color=f"C{i}", alpha=0.2, lw=0)
            lowest[controller] = float(np.nanmin(lo)) if np.isfinite(lo).any() else math.nan
        clip_margin_axis(ax, lowest, half_widths[scenario])
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_ylabel("lateral margin [m]")
        look.title(ax, scenario if look.paper else f"{scenario}: median and {BAND[0]}-{BAND[1]} % band",
                   panel=len(scenarios) > 1)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize="small")
    axes[-1, 0].set_xlabel("t [s]")
    return fig


def pareto_figure(summary: pd.DataFrame, look: Look = Look()):
    """Median updates vs median J_quad per controller, one panel per scenario, coloured by violation rate.

    An axis is logarithmic when its values span more than a decade.
    """
    rows = []
    for (scenario, controller), g in summary[summary["status"] != "error"].groupby(["scenario", "controller"],
                                                                                     sort=False):
        rows.append((scenario, controller, np.nanmedian(numeric(g["updates"])), np.nanmedian(numeric(g["J_quad"])),
                     np.nanmean(numeric(g["violated"]))))
    if not rows:
        raise LanebenchError("no finished runs to plot")
    scen = list(dict.fromkeys(r[0] for r in rows))
    fig, axes = plt.subplots(1, len(scen), figsize=look.figsize(5 * len(scen) + 1, 4.5, across=len(scen)),
                             squeeze=False, layout="constrained")
    sc = None
    for ax, scenario in zip(axes[0], scen):
        mine = [r for r in rows if r[0] == scenario]
        sc = ax.scatter([r[2] for r in mine], [r[3] for r in mine], c=[r[4] for r in mine], cmap=PARETO_CMAP,
                        vmin=0.0, vmax=1.0, s=60, edgecolors="k")
        for scale, axis, values in ((ax.set_xscale, ax.xaxis, [r[2] for r in mine]),
                                    (ax.set_yscale, ax.yaxis, [r[3] for r in mine])):
            v = np.array([x for x in values if np.isfinite(x) and x > 0])
            if len(v) and v.max() > 10 * v.min():
                scale("log")
                plain = matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}")  # 20, 50, 100: short labels
                axis.set_minor_locator(matplotlib.ticker.LogLocator(subs=(2.0, 5.0)))
                axis.set_major_formatter(plain)
                axis.set_minor_formatter(plain)
        ax.set_xlabel(f"{METRIC['updates'].header} (median)")
        ax.set_ylabel(f"{METRIC['J_quad'].header} (median)")
        look.title(ax, scenario, panel=len(scen) > 1)
        ax.grid(alpha=0.3, which="both")
    fig.colorbar(sc, ax=axes[0].tolist(), label="violation rate")
    fig.canvas.draw()  # final limits and layout before the labels are placed
    for ax, scenario in zip(axes[0], scen):
        place_labels(ax, [(r[2], r[3]) for r in rows if r[0] == scenario], [r[1] for r in rows if r[0] == scenario])
    return fig


def place_labels(ax, points, texts) -> list:
    """Annotate each point with its text at the first of LABEL_OFFSETS [pt] whose box stays inside the axes
    and overlaps no earlier label and no marker; when none does, the one with the fewest overlaps."""
    renderer = ax.figure.canvas.get_renderer()
    inside = ax.get_window_extent(renderer)
    markers = [ax.transData.transform(p) for p in points]
    placed = []
    for xy, text in zip(points, texts):
        best = None
        for dx, dy in LABEL_OFFSETS:
            ann = ax.annotate(text, xy, xytext=(dx, dy), textcoords="offset points", fontsize="small",
                              ha="left" if dx > 0 else "right" if dx < 0 else "center",
                              va="bottom" if dy > 0 else "top" if dy < 0 else "center")
            ann.set_in_layout(False)
            box = ann.get_window_extent(renderer)
            clash = (sum(box.overlaps(b) for b in placed) + sum(box.contains(*m) for m in markers)
                     + (not (inside.contains(box.x0, box.y0) and inside.contains(box.x1, box.y1))))
            if best is None or clash < best[0]:
                if best is not None:
                    best[1].remove()
                best = (clash, ann, box)
            else:
                ann.remove()
            if clash == 0:
                break
        placed.append(best[2])
    return placed


def plot_suite(out: Path, summary: pd.DataFrame, dest: Path | None = None, formats=FORMATS,
               look: Look = Look()) -> list[Path]:
    """The suite figures (margin, pareto) into ``dest`` (default DIR/figures/); without any stored trace the
    margin figure is left out with a warning saying which runs lack one and how to store them."""
    dest = Path(dest) if dest else Path(out) / "figures"
    with look.context():
        try:
            paths = save(margin_figure(out, summary, look), dest / "margin", formats)
        except NoTraceError as exc:
            warnings.warn(str(exc), stacklevel=2)
            paths = []
        return paths + save(pareto_figure(summary, look), dest / "pareto", formats)
