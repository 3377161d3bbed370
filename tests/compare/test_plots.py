"""Figures: files are written (PNG and PDF) and the axes carry the expected labels."""

import io
import json
import re

import numpy as np
import pandas as pd
import pytest

from lanebench.compare import plots
from lanebench.compare.runner import run_suite
from lanebench.compare.store import load_trace, update_flags
from lanebench.compare.suite import load_suite
from lanebench.plants import Scenario
from lanebench.compare.tables import load_summary
from suite_text import PAPER_START, suite_toml

SUITE = suite_toml("tiny", PAPER_START, seeds=2, horizon=1.0, dt=0.002)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("plots")
    (root / "tiny.toml").write_text(SUITE)
    out = root / "out"
    records = run_suite(load_suite(str(root / "tiny.toml")), out, jobs=1)
    return out, records


def test_run_figures_written_with_labels(results):
    out, records = results
    rid = next(r["run_id"] for r in records if r["controller_id"] == "lqr_20hz")
    paths = plots.plot_run(out, rid)
    assert sorted(p.name for p in paths) == sorted(f"{n}.{f}" for n in ("trajectory", "states", "events", "inputs")
                                                   for f in ("png", "pdf"))
    for p in paths:
        head = p.read_bytes()[:8]
        assert head.startswith(b"\x89PNG") if p.suffix == ".png" else head.startswith(b"%PDF")
    record, trace = plots.load_run(out, rid)
    fig = plots.trajectory_figure(record, trace)
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("x [m]", "y [m]")
    legend = fig.legends[0]  # a figure legend below the axes, never over the path
    assert sum("lane boundary" in t.get_text() for t in legend.get_texts()) == 1
    assert ax.get_legend() is None
    # the fixture's run stays in the lane: no highlight
    assert not [a for a in ax.get_lines() if a.get_gid() in ("outside", "max_excursion")]
    fig = plots.states_figure(record, trace)
    assert [a.get_ylabel() for a in fig.axes] == ["x [m]", "y [m]", "θ [rad]"]
    assert fig.axes[-1].get_xlabel() == "t [s]"
    fig = plots.events_figure(record, trace)
    assert [a.get_ylabel() for a in fig.axes] == ["cumulative updates", "inter-event interval [s]"]
    # the cumulative-updates curve ends at the number of updates in the trace (20 Hz for 1 s: 20)
    assert fig.axes[0].lines[0].get_ydata()[-1] == update_flags(trace).sum() == 20
    # the inter-event intervals are the periodic trigger's 0.05 s
    np.testing.assert_allclose(fig.axes[1].lines[0].get_ydata(), 0.05, atol=1e-9)


def test_lane_boundaries_are_at_half_width(results):
    """Independent check: the geometric lane offset of each boundary point is +-r_hw."""
    out, records = results
    scenario = Scenario.from_spec(records[0]["scenario"])
    s = np.linspace(0, scenario.reference.period, 50)
    _, left, right = plots.lane_boundaries(scenario.reference, 0.2, s)
    np.testing.assert_allclose(scenario.lane.offsets(left, s), 0.2, atol=1e-9)
    np.testing.assert_allclose(scenario.lane.offsets(right, s), -0.2, atol=1e-9)


def test_suite_figures(results, tmp_path):
    out, records = results
    paths = plots.plot_suite(out, load_summary(out), tmp_path)
    assert sorted(p.name for p in paths) == ["margin.pdf", "margin.png", "pareto.pdf", "pareto.png"]
    summary = load_summary(out)
    fig = plots.margin_figure(out, summary)
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("t [s]", "lateral margin [m]")
    # the median curve of lqr at t = 0 is the initial geometric margin r_hw - |d(x0)|
    curves, missing = plots.margin_curves(out, summary)
    assert missing == []
    t, m = curves[("ellipse", "lqr")]
    rec = json.loads((out / "runs" / f"{records[0]['run_id']}.json").read_text())
    sc = Scenario.from_spec(rec["scenario"])
    x0 = load_trace(out, records[0]["run_id"])["x"][0]
    assert m.shape == (2, plots.MARGIN_POINTS)
    assert m[0, 0] == pytest.approx(0.2 - abs(sc.lane.offset(x0, 0.0)), abs=1e-12)
    fig = plots.pareto_figure(summary)
    ax = fig.axes[0]
    assert (ax.get_xlabel(), ax.get_ylabel()) == ("updates (median)", "J_quad (median)")
    assert fig.axes[1].get_ylabel() == "violation rate"


def test_unknown_run_is_an_error(results):
    out, _ = results
    from lanebench.plants.errors import LanebenchError
    with pytest.raises(LanebenchError, match="no run 'nope'"):
        plots.plot_run(out, "nope")


def pdf_font_subtypes(path) -> set[bytes]:
    """The /Subtype of every font object in a PDF (matplotlib writes them uncompressed)."""
    objects = re.split(rb"\bendobj\b", path.read_bytes())
    return {m.group(1) for obj in objects if re.search(rb"/Type\s*/Font\b", obj)
            for m in [re.search(rb"/Subtype\s*/(\w+)", obj)] if m}


def test_pdf_font_scan_sees_type3(tmp_path):
    """The scan itself: matplotlib's default (fonttype 3) is seen as Type3, 42 as TrueType-based."""
    import matplotlib.pyplot as plt
    for fonttype, expected in ((3, b"Type3"), (42, None)):
        with plt.rc_context({"pdf.fonttype": fonttype}):
            fig, ax = plt.subplots()
            ax.set_xlabel("x [m] θ")
            fig.savefig(tmp_path / f"f{fonttype}.pdf")
            plt.close(fig)
        found = pdf_font_subtypes(tmp_path / f"f{fonttype}.pdf")
        assert (expected in found) if expected else (found and b"Type3" not in found)


def test_every_written_pdf_embeds_truetype(results, tmp_path):
    """Run, suite and falsify-convergence figures: fonts are TrueType (Type 42), no Type 3."""
    from lanebench.compare.falsify import Search, convergence_figure
    out, records = results
    written = plots.plot_run(out, records[0]["run_id"], tmp_path / "run") + plots.plot_suite(
        out, load_summary(out), tmp_path / "suite")
    search = Search("ellipse", "lqr", "random", 0, 3, run_ids=["a", "b", "c"], margins=[0.1, -0.02, 0.05],
                    draws=[{}, {}, {}])
    written += plots.save(convergence_figure(search), tmp_path / "falsify")
    pdfs = [p for p in written if p.suffix == ".pdf"]
    assert len(pdfs) == 7
    for p in pdfs:
        subtypes = pdf_font_subtypes(p)
        assert subtypes and b"Type3" not in subtypes, (p.name, subtypes)
        assert subtypes <= {b"TrueType", b"Type0", b"CIDFontType2"}, (p.name, subtypes)


def test_paper_style_sizes_text_and_no_titles(results, tmp_path):
    """--style paper: 3.5 in wide (7.16 with --width double), 8 pt labels, no titles; default keeps them."""
    import matplotlib.pyplot as plt
    out, records = results
    record, trace = plots.load_run(out, records[0]["run_id"])
    summary = load_summary(out)
    for look, width in ((plots.Look("paper"), 3.5), (plots.Look("paper", plots.width_arg("double")), 7.16)):
        with look.context():
            figs = [make(record, trace, look) for make in plots.RUN_FIGURES.values()]
            figs += [plots.margin_figure(out, summary, look), plots.pareto_figure(summary, look)]
            for fig in figs:
                assert fig.get_size_inches()[0] == pytest.approx(width)
                assert all(ax.get_title() == "" for ax in fig.axes)
                assert fig.axes[0].xaxis.label.get_fontsize() == 8.0
                plt.close(fig)
    with plots.Look().context():
        fig = plots.trajectory_figure(record, trace)
        assert fig.axes[0].get_title() == f"ellipse / {record['controller_id']} / seed {record['seed']}"
        assert fig.get_size_inches()[0] == 5.5 and fig.axes[0].xaxis.label.get_fontsize() == 10.0
        plt.close(fig)


def test_plot_cli_style_and_width(results, tmp_path, capsys):
    from lanebench.compare.cli import main
    out, records = results
    assert main(["plot", str(out), "--run", records[0]["run_id"], "--style", "paper", "--width", "3",
                 "--dest", str(tmp_path), "--format", "pdf"]) == 0
    assert b"Type3" not in pdf_font_subtypes(tmp_path / "trajectory.pdf")
    for bad, field in ((["--width", "wide"], "--width: 'wide'"), (["--width", "-1"], "--width: must be positive"),
                       (["--style", "poster"], "--style: 'poster'")):
        assert main(["plot", str(out), *bad, "--dest", str(tmp_path)]) == 2
        assert field.split(":")[0] in capsys.readouterr().err


def test_trajectory_highlights_the_stretch_outside_the_lane():
    """A hand-built trace on a straight lane (y = 0, r_hw = 0.2 m): y rises to 0.26 m and back, so the
    samples with |y| > 0.2 are outside; the highlight covers them (plus one neighbour each side) and the
    marker sits at the peak, 6 cm outside, t = 0.5 s."""
    from lanebench.plants import Limits, make_reference
    scenario = Scenario(reference=make_reference("sine", speed=0.5, amplitude=0.0, wavelength=4.0),
                        lane_half_width=0.2, x0=(0.0, 0.0, 0.0), horizon=1.0, dt=0.01,
                        limits=Limits(-1.0, 1.0, -1.0, 1.0))
    t = np.arange(101) * 0.01
    y = 0.26 * np.sin(np.pi * t)
    trace = {"t": t, "x": np.column_stack([0.5 * t, y, np.zeros_like(t)]), "updated": np.ones(100, bool)}
    record = {"scenario": scenario.to_spec(), "scenario_id": "lane", "controller_id": "hand", "seed": 0}
    fig = plots.trajectory_figure(record, trace)
    lines = {a.get_gid(): a for a in fig.axes[0].get_lines() if a.get_gid()}
    outside = np.abs(y) > 0.2
    drawn = np.isfinite(lines["outside"].get_ydata())
    k = np.flatnonzero(outside)
    expected = np.zeros_like(outside)
    expected[k.min() - 1:k.max() + 2] = True
    np.testing.assert_array_equal(drawn, expected)
    np.testing.assert_allclose(lines["outside"].get_ydata()[drawn], y[drawn])
    assert (lines["max_excursion"].get_xdata()[0], lines["max_excursion"].get_ydata()[0]) == (0.25, y[50])
    labels = [txt.get_text() for txt in fig.legends[0].get_texts()]
    assert f"outside the lane ({outside[:-1].sum() * 0.01:.3g} s)" in labels
    assert "max excursion 6 cm (t = 0.5 s)" in labels


def test_run_selectors_resolve_to_the_right_run(results, capsys):
    from lanebench.compare.cli import main
    from lanebench.compare.tables import resolve_run
    from lanebench.plants.errors import LanebenchError
    out, records = results
    summary = load_summary(out)
    for r in records:
        assert resolve_run(summary, f"{r['controller_id']}/{r['scenario_id']}@{r['seed']}") == r["run_id"]
        assert resolve_run(summary, f"{r['controller_id']}@{r['seed']}") == r["run_id"]
        assert resolve_run(summary, r["run_id"]) == r["run_id"]
    with pytest.raises(LanebenchError, match="'lqr' matches 2 runs"):
        resolve_run(summary, "lqr")
    with pytest.raises(LanebenchError, match="no run matches 'lqr/nowhere'"):
        resolve_run(summary, "lqr/nowhere")
    r = records[0]
    assert main(["plot", str(out), "--run", f"{r['controller_id']}@{r['seed']}", "--format", "png"]) == 0
    assert capsys.readouterr().out.split()[0].endswith(f"{r['run_id']}/trajectory.png")
    assert main(["table", str(out), "--ids", "--format", "csv"]) == 0
    listed = pd.read_csv(io.StringIO(capsys.readouterr().out))
    assert sorted(listed["run_id"]) == sorted(r["run_id"] for r in records)
    assert set(zip(listed["controller"], listed["seed"])) == {(r["controller_id"], r["seed"]) for r in records}


def test_margin_axis_is_clipped_with_a_note_when_one_curve_dives():
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots()
    t = np.linspace(0, 1, 50)
    ax.plot(t, 0.1 - 0.05 * t)
    ax.plot(t, 0.1 - 6.1 * t)  # a run that diverges to -6 m
    assert plots.clip_margin_axis(ax, {"steady": 0.05, "diverging": -6.0}, 0.2) == ["diverging"]
    assert ax.get_ylim() == pytest.approx((-0.2, 0.22))
    note = [a for a in ax.texts if a.get_gid() == "off_scale"]
    assert len(note) == 1 and note[0].get_text() == "off scale: diverging (min -6 m)"
    fig2, ax2 = plt.subplots()
    ax2.plot(t, -0.1 * t)
    before = ax2.get_ylim()
    assert plots.clip_margin_axis(ax2, {"a": -0.1}, 0.2) == [] and ax2.get_ylim() == before and not ax2.texts
    plt.close(fig)
    plt.close(fig2)


def test_pareto_is_colour_blind_safe_and_its_labels_do_not_overlap():
    """Six controllers, four of them at nearly the same point: every label inside the axes, none overlapping."""
    rows = []
    for c, (upd, jq, viol) in {"alpha_long_name": (100, 1.0, 0.0), "beta_long_name": (101, 1.01, 0.5),
                               "gamma_long_name": (102, 0.99, 1.0), "delta_long_name": (100, 1.02, 0.0),
                               "eps": (500, 3.0, 0.0), "zeta": (20, 0.2, 0.25)}.items():
        for seed in range(2):
            rows.append({"run_id": f"{c}{seed}", "scenario": "sc", "controller": c, "seed": seed, "status": "ok",
                         "updates": upd, "J_quad": jq, "violated": seed < 2 * viol})
    fig = plots.pareto_figure(pd.DataFrame(rows))
    ax = fig.axes[0]
    assert ax.collections[0].get_cmap().name == "cividis"
    renderer = fig.canvas.get_renderer()
    boxes = [a.get_window_extent(renderer) for a in ax.texts]
    assert sorted(a.get_text() for a in ax.texts) == sorted({r["controller"] for r in rows})
    inside = ax.get_window_extent(renderer)
    for i, b in enumerate(boxes):
        assert inside.x0 <= b.x0 and b.x1 <= inside.x1 and inside.y0 <= b.y0 and b.y1 <= inside.y1
        assert not any(b.overlaps(o) for o in boxes[i + 1:])


def test_inputs_figure_marks_the_clipped_steps(results):
    """The fixture run's inputs with a hand-made command: steps 3 and 7 of v commanded beyond the box."""
    import matplotlib.pyplot as plt
    out, records = results
    record, trace = plots.load_run(out, records[0]["run_id"])
    lim = Scenario.from_spec(record["scenario"]).limits
    u = np.clip(trace["u"], [lim.v_min, lim.w_min], [lim.v_max, lim.w_max])
    u[[3, 7], 0] = lim.v_max
    u_cmd = u.copy()
    u_cmd[[3, 7], 0] = lim.v_max + 1.0
    fig = plots.inputs_figure(record, {**trace, "u": u, "u_cmd": u_cmd})
    v_ax, w_ax = fig.axes
    marks = [a for a in v_ax.get_lines() if a.get_gid() == "saturated"]
    np.testing.assert_array_equal(marks[0].get_xdata(), trace["t"][[3, 7]])
    np.testing.assert_array_equal(marks[0].get_ydata(), [lim.v_max, lim.v_max])
    assert not [a for a in w_ax.get_lines() if a.get_gid() == "saturated"]
    assert sorted(a.get_ydata()[0] for a in v_ax.get_lines() if a.get_gid() == "limit") == [lim.v_min, lim.v_max]
    plt.close(fig)


def test_overlay_draws_every_controller_of_one_scenario_and_seed(results, tmp_path, capsys):
    from lanebench.compare.cli import main
    out, records = results
    seed = records[0]["seed"]
    mine = {r["controller_id"]: r for r in records if r["seed"] == seed}
    assert len(mine) == 2  # lqr and lqr_20hz share each seed
    fig = plots.overlay_figure(out, load_summary(out), "ellipse", seed)
    paths = {a.get_gid()[:-len(": path")]: a for a in fig.axes[0].get_lines() if (a.get_gid() or "").endswith("path")}
    assert set(paths) == set(mine)
    for controller, r in mine.items():
        np.testing.assert_array_equal(paths[controller].get_xdata(), load_trace(out, r["run_id"])["x"][:, 0])
    assert main(["plot", str(out), "--overlay", f"ellipse@{seed}", "--dest", str(tmp_path), "--format", "pdf"]) == 0
    assert capsys.readouterr().out.strip() == str(tmp_path / f"overlay_ellipse_seed{seed}.pdf")
    assert main(["plot", str(out), "--overlay", "nowhere"]) == 2
    assert "no scenario 'nowhere'" in capsys.readouterr().err


def test_animation_gif_has_one_frame_per_sample_and_the_robot_moves(results, tmp_path):
    from PIL import Image
    out, records = results
    path = plots.animate_run(out, records[0]["run_id"], tmp_path, frames=12)
    assert path.read_bytes()[:6] == b"GIF89a"
    with Image.open(path) as gif:
        assert gif.n_frames == 12
        first = np.asarray(gif.convert("RGB"))
        gif.seek(11)
        last = np.asarray(gif.convert("RGB"))
    assert (first != last).any()
