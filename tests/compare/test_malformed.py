"""The corpus of malformed inputs: each gives exit 2 and one line on stderr naming the field or option.

Run in-process through ``cli.main`` (nothing is simulated: every case is refused before a run starts).
"""

import shutil
from collections import namedtuple

import pytest
from suite_text import suite_toml

from lanebench.compare import cli
from lanebench.compare.suite import load_suite

SCENARIO = """
[[scenarios]]
id = "e"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
x0 = [1.1, 0.2, 0.0]
"""
GOOD = suite_toml("good", SCENARIO)



def with_sweep(sweep: str) -> str:
    return suite_toml("swept", SCENARIO.replace("x0 = [1.1, 0.2, 0.0]", f"sweep = {sweep}"))


# One-place edits of GOOD (old, new, named: text the error line must contain), every suite field.
X0 = 'x0 = [1.1, 0.2, 0.0]'
REF = 'reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }'
LIM = 'limits = { v_max = 6.04, w_max = 6.04 }'
C2 = 'kind = "lqr"\ntrigger = { kind = "periodic", rate_hz = 20 }'
C1 = 'id = "lqr"\nkind = "lqr"\n'
SW = X0 + '\nsweep = '
SUBS = [
    ('name = "good"', 'name = 3', "name"),
    ('name = "good"', 'name = ""', "name"),
    ('name = "good"', 'name = ["a"]', "name"),
    ('seeds = 1', 'seeds = 0', "seeds"),
    ('seeds = 1', 'seeds = -3', "seeds"),
    ('seeds = 1', 'seeds = 1.5', "seeds"),
    ('seeds = 1', 'seeds = true', "seeds"),
    ('seeds = 1', 'seeds = []', "seeds"),
    ('seeds = 1', 'seeds = [1, 1]', "seeds"),
    ('seeds = 1', 'seeds = [-1]', "seeds"),
    ('seeds = 1', 'seeds = [0.5]', "seeds"),
    ('seed = 0', 'seed = -1', "seed"),
    ('seed = 0', 'seed = "x"', "seed"),
    ('seed = 0', 'seed = 1.5', "seed"),
    ('seed = 0', 'seed = true', "seed"),
    ('seed = 0', 'seed = 0\ncolour = 1', "colour"),
    ('seed = 0', 'seed = 0\nscenario = 1', "scenario"),
    ('horizon = 0.5', 'horizon = 0', "horizon"),
    ('horizon = 0.5', 'horizon = -1.0', "horizon"),
    ('horizon = 0.5', 'horizon = "long"', "horizon"),
    ('horizon = 0.5', 'horizon = true', "horizon"),
    ('horizon = 0.5', 'horizon = nan', "horizon"),
    ('horizon = 0.5', 'horizon = inf', "horizon"),
    ('horizon = 0.5', 'horizon = 0.0005', "horizon"),
    ('dt = 0.001', 'dt = -0.001', "dt"),
    ('dt = 0.001', 'dt = "1ms"', "dt"),
    ('dt = 0.001', 'dt = 1.0', "dt"),
    ('lane_half_width = 0.2', 'lane_half_width = [0.2]', "lane_half_width"),
    ('lane_half_width = 0.2', 'lane_half_width = inf', "lane_half_width"),
    ('lane_half_width = 0.2', 'lane_half_width = true', "lane_half_width"),
    ('lane_half_width = 0.2', '', "lane_half_width"),
    (LIM, 'limits = 6.04', "limits"),
    (LIM, 'limits = { v_max = 6.04 }', "w_max"),
    (LIM, 'limits = { v_max = -1.0, w_max = 6.04 }', "v_max"),
    (LIM, 'limits = { v_max = 6.04, w_max = 6.04, v_min = 7.0 }', "v_min"),
    (LIM, 'limits = { v_max = 6.04, w_max = 6.04, a_max = 1.0 }', "a_max"),
    (LIM, 'limits = { v_max = "fast", w_max = 6.04 }', "v_max"),
    (LIM, '', "limits"),
    (X0, 'x0 = "origin"', "x0"),
    (X0, 'x0 = [1.1, 0.2, "north"]', "x0"),
    (X0, 'x0 = [1.1, 0.2, 0.0, 0.0]', "x0"),
    (X0, 'x0 = [5.0, 5.0, 0.0]', "x0"),
    (X0, 'x0 = [1.1, 0.2, true]', "x0"),
    (X0, '', "x0"),
    (X0, X0 + '\nallow_outside_start = 1', "allow_outside_start"),
    (X0, X0 + '\nnoise_std = [-0.1, 0.0, 0.0]', "noise_std"),
    (X0, X0 + '\nnoise_std = [0.1, 0.0]', "noise_std"),
    (X0, X0 + '\nnoise_std = 0.1', "noise_std"),
    (X0, X0 + '\ndisturbance = [0.1]', "disturbance"),
    (X0, X0 + '\ndisturbance = "wind"', "disturbance"),
    (X0, X0 + '\ndisturbance = [[0.1, 0.0], [0.1]]', "disturbance"),
    (X0, X0 + '\nactuator_gain = [0.0, 1.0]', "actuator_gain"),
    (X0, X0 + '\nactuator_gain = [1.0]', "actuator_gain"),
    (X0, X0 + '\ninput_delay = -1', "input_delay"),
    (X0, X0 + '\ninput_delay = 1.5', "input_delay"),
    (X0, X0 + '\ninput_delay = 500', "input_delay"),
    (X0, X0 + '\ninput_delay = true', "input_delay"),
    (X0, X0 + '\nspeed = 1', "speed"),
    (X0, X0 + '\nid = "f"', "id"),
    ('id = "e"', 'id = 3', "id"),
    ('id = "e"', 'id = ""', "id"),
    ('id = "e"', '', "id"),
    (REF, 'reference = "ellipse"', "reference"),
    (REF, 'reference = { r1 = 1.3 }', "reference"),
    (REF, 'reference = { kind = "oval" }', "reference.kind' = 'oval'"),
    (REF, 'reference = { kind = 3 }', "reference"),
    (REF, 'reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8, r3 = 1 }', "r3"),
    (REF, 'reference = { kind = "ellipse", r1 = -1.3, r2 = 1.0, omega = 0.8 }', "r1"),
    (REF, 'reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = "fast" }', "omega"),
    (REF, 'reference = { kind = "circle", radius = 0.0 }', "radius"),
    (REF, '', "reference"),
    (SW[:len(X0)], SW + '1', "sweep"),
    (SW[:len(X0)], SW + '{ mode = "latin" , heading = [0.1] }', "mode"),
    (SW[:len(X0)], SW + '{ mode = "grid" }', "sweep' = {'mode': 'grid'}: names no axis"),
    (SW[:len(X0)], SW + '{ offset = [1.5] }', "offset"),
    (SW[:len(X0)], SW + '{ offset = 0.5 }', "offset"),
    (SW[:len(X0)], SW + '{ offset = [] }', "offset"),
    (SW[:len(X0)], SW + '{ heading = ["a"] }', "heading"),
    (SW[:len(X0)], SW + '{ heading = [0.1], draws = 3 }', "draws"),
    (SW[:len(X0)], SW + '{ mode = "random", heading = [-0.1, 0.1] }', "draws"),
    (SW[:len(X0)], SW + '{ mode = "random", draws = 0, heading = [-0.1, 0.1] }', "draws"),
    (SW[:len(X0)], SW + '{ mode = "random", draws = 2, heading = [0.1, -0.1] }', "heading"),
    (SW[:len(X0)], SW + '{ mode = "random", draws = 2, heading = [0.1] }', "heading"),
    (SW[:len(X0)], SW + '{ mode = "random", draws = 2, heading = [0.0, 0.1], knots = 0 }', "knots"),
    (SW[:len(X0)], SW + '{ heading = [0.1], knots = 2 }', "knots"),
    (SW[:len(X0)], SW + '{ input_delay = [0.5] }', "input_delay"),
    (SW[:len(X0)], SW + '{ reference = [1] }', "reference"),
    (SW[:len(X0)], SW + '{ heading = [0.1], speed = [1] }', "speed"),
    (SW[:len(X0)], SW + '{ lane_half_width = [-0.2] }', "lane_half_width"),
    (SW[:len(X0)], SW + '{ k_v = [0.0] }', "actuator_gain"),
    (SW[:len(X0)], 'noise_std = [0.01, 0.0, 0.0]\n' + SW + '{ noise_scale = [-1.0] }', "noise_std"),
    (SW[:len(X0)], SW + '{ input_delay = [1000] }', "input_delay"),
    (C1, 'id = "lqr"\nkind = "lqrr"\n', "kind"),
    (C1, 'id = "lqr"\nkind = 3\n', "kind"),
    (C1, 'id = "lqr"\n', "kind"),
    (C1, 'id = "lqr"\nkind = "lqr"\ngain = 2\n', "gain"),
    (C1, 'id = "lqr"\nkind = "lqr"\nQ = [[1, 0], [0, 1]]\n', "Q"),
    (C1, 'id = "lqr"\nkind = "lqr"\nQ = "identity"\n', "Q"),
    (C1, 'id = "lqr"\nkind = "lqr"\nR = [[-1, 0], [0, 1]]\n', "R"),
    (C1, 'id = "lqr"\nkind = "lqr"\nQ = [[1, 0, 0], [0, 1, 0], [0, 0, nan]]\n', "Q"),
    (C1, 'id = "lqr_20hz"\nkind = "lqr"\n', "id"),
    (C1, 'id = 5\nkind = "lqr"\n', "id"),
    (C1, 'kind = "lqr"\n', "id"),
    (C1, 'id = "lqr"\nkind = "nosuchmodule:Thing"\n', "kind"),
    (C1, 'id = "lqr"\nkind = "lanebench.controllers.lqr:NoSuch"\n', "kind"),
    (C1, 'id = "lqr"\nkind = "cbf_qp"\nnominal = "nope"\n', "nominal"),
    (C1, 'id = "lqr"\nkind = "cbf_qp"\nlookahead = -0.1\n', "lookahead"),
    (C1, 'id = "lqr"\nkind = "cbf_qp"\nsolver = "nosolver"\n', "solver"),
    (C1, 'id = "lqr"\nkind = "nmpc"\nN = 0\n', "N"),
    (C1, 'id = "lqr"\nkind = "nmpc"\ndelta = -0.05\n', "delta"),
    (C1, 'id = "lqr"\nkind = "nmpc"\nlane = "on"\nlane_margin = 0.3\n', "lane"),
    (C1, 'id = "lqr"\nkind = "nmpc"\nsolver = "nosolver"\n', "solver"),
    (C1, 'id = "lqr"\nkind = "et_adp"\nalpha = -1\n', "alpha"),
    (C2, 'kind = "lqr"\ntrigger = { kind = "sometimes" }', "trigger.kind' = 'sometimes'"),
    (C2, 'kind = "lqr"\ntrigger = { kind = "periodic", rate_hz = -20 }', "rate_hz"),
    (C2, 'kind = "lqr"\ntrigger = { kind = "periodic", rate_hz = "fast" }', "rate_hz"),
    (C2, 'kind = "lqr"\ntrigger = { kind = "periodic" }', "trigger.rate_hz' = None: is required"),
    (C2, 'kind = "lqr"\ntrigger = { kind = "periodic", rate_hz = 20, phase = 1 }', "trigger.phase' = 1: unknown key of periodic"),
    (C2, 'kind = "lqr"\ntrigger = 20', "trigger"),
    (C2, 'kind = "lqr"\ntrigger = { rate_hz = 20 }', "trigger"),
    (C2, 'kind = "lqr"\ntrigger = { kind = "state_error", sigma = -1, eps = 0.01 }', "sigma"),
    (C2, 'kind = "lqr"\ntrigger = { kind = "safety_event" }', "trigger.kind' = 'safety_event': needs a safety filter"),
    ('[scenario_defaults]', 'scenario_defaults = 1\n[x]', "scenario_defaults"),
    ('[scenario_defaults]', '[scenario_defaults]\nid = "d"', "id"),
    ('[scenario_defaults]', '[scenario_defaults]\ncolour = 1', "colour"),
    ('name = "good"', 'name = "good"\nscenarios = 3', "TOML"),
    ('name = "good"', 'name = "good"\ncontrollers = []', "controllers"),
    ('[[controllers]]\nid = "lqr"', '[[scenarios]]\nid = "e"', "id"),
    ('name = "good"', 'name = "good', "TOML"),
    ('name = "good"', 'name = "good"\nname = "twice"', "TOML"),
    ('seeds = 1', 'seeds = 1 1', "TOML"),
]


Case = namedtuple("Case", "suite argv named")  # suite: bytes or str of the file, None: GOOD; named: in the line

CASES = {
    "latin1_suite": Case("name = \"caf\xe9\"\n".encode("latin-1") + GOOD.encode(), [], "not UTF-8"),
    "binary_suite": Case(bytes(range(256)), [], "offset"),
    "out_is_a_file": Case(None, ["--out", "{tmp}/afile"], "--out: "),
    "out_uncreatable": Case(None, ["--out", "/proc/lanebench/x"], "--out: cannot write"),
    "out_under_a_file": Case(None, ["--out", "{tmp}/afile/sub"], "--out: cannot write"),
    "out_empty": Case(None, ["--out", ""], "--out: ''"),
    "seeds_absurd": Case(GOOD.replace("seeds = 1", "seeds = 100000000"), [], "'seeds' = 100000000"),
    "seeds_option_absurd": Case(None, ["--seeds", "100000000"], "'--seeds' = 100000000"),
    "horizon_absurd": Case(GOOD.replace("horizon = 0.5", "horizon = 1e7"), [], ".horizon' = 10000000.0"),
    "draws_absurd": Case(with_sweep('{ mode = "random", draws = 1000000000, heading = [-0.1, 0.1] }'), [],
                         "sweep.draws' = 1000000000"),
    "name_traversal": Case(GOOD.replace('name = "good"', 'name = "../../escape"'), [], "'name' = '../../escape'"),
    "name_absolute": Case(GOOD.replace('name = "good"', 'name = "/tmp/abs"'), [], "'name' = '/tmp/abs'"),
    "name_dotdot": Case(GOOD.replace('name = "good"', 'name = ".."'), [], "'name' = '..'"),
    "name_control_char": Case(GOOD.replace('name = "good"', 'name = "a\\nb"'), [], "'name' = 'a\\nb'"),
    "trigger_rate_above_1_over_dt": Case(GOOD.replace("rate_hz = 20", "rate_hz = 2000"), [],
                                         "'controllers[1] (id \"lqr_20hz\").trigger.rate_hz' = 2000"),
    "nmpc_delta_not_whole_steps": Case(GOOD + '[[controllers]]\nid = "mpc"\nkind = "nmpc"\ndelta = 0.0015\n', [],
                                       "'controllers[2] (id \"mpc\").delta' = 0.0015"),
    "nmpc_delta_below_dt": Case(GOOD + '[[controllers]]\nid = "mpc"\nkind = "nmpc"\ndelta = 0.0004\n', [],
                                "'controllers[2] (id \"mpc\").delta' = 0.0004"),
    "x0_heading_1e300": Case(GOOD.replace("x0 = [1.1, 0.2, 0.0]", "x0 = [1.1, 0.2, 1e300]"), [], ".x0' = [1.1, 0.2, 1e+300]"),
    "x0_position_1e12": Case(GOOD.replace("x0 = [1.1, 0.2, 0.0]", "x0 = [1e12, 0.2, 0.0]\nallow_outside_start = true"), [],
                             ".x0' = [1000000000000.0, 0.2, 0.0]"),
    **{f"edit{i:03d}_{named}": Case(GOOD.replace(old, new, 1), [], named) for i, (old, new, named) in enumerate(SUBS)},
    "controller_sweep_absurd": Case(GOOD.replace("seeds = 1", "seeds = 100").replace(
        'id = "lqr"\nkind = "lqr"\n', 'id = "lqr"\nkind = "lqr"\nsweep = { Q = [%s], R = [%s] }\n' % (
            ", ".join(["[[1, 0, 0], [0, 1, 0], [0, 0, 1]]"] * 40), ", ".join(["[[1, 0], [0, 1]]"] * 40))), [],
        "'seeds' = 100: makes the work 160100 runs"),  # (40 x 40 + 1) controllers x 100 seeds
    "grid_absurd": Case(with_sweep("{ heading = [%s], offset = [%s] }" % (", ".join(["0.1"] * 400),
                                                                           ", ".join(["0.0"] * 400))), [],
                        "sweep' = 'grid'"),  # 160000 cases x 2 controllers
}


def test_every_edit_applies():
    assert all(old in GOOD for old, _, _ in SUBS)


def _run(tmp_path, capsys, case: Case, command: str = "run"):
    path = tmp_path / "suite.toml"
    text = GOOD if case.suite is None else case.suite
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    (tmp_path / "afile").write_text("")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in case.argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "res")]
    code = cli.main([command, str(path), *argv])
    return code, capsys.readouterr()


@pytest.mark.parametrize("name", sorted(CASES))
def test_malformed_input_is_one_line_exit_2(name, tmp_path, capsys):
    case = CASES[name]
    code, cap = _run(tmp_path, capsys, case)
    lines = cap.err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("lanebench: error: "), cap.err
    assert case.named in lines[0], lines[0]
    assert cap.out == ""


def test_absurd_size_names_the_numbers_and_the_override(tmp_path, capsys):
    _, cap = _run(tmp_path, capsys, CASES["seeds_absurd"])
    # 1e8 seeds x 1 scenario x 2 controllers; 0.5 s / 1 ms = 500 steps; decimated traces (the default): at most
    # 50 + 3 samples of 96 bytes (step, t, x, x_ref, u, u_cmd) and 500 bits, 5151 bytes per run
    assert "200000000 runs" in cap.err and "100000000000 steps in all" in cap.err and "1.03e+03 GB" in cap.err
    assert "--allow-large" in cap.err


def test_allow_large_lifts_the_limit_at_load(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(GOOD.replace("horizon = 0.5", "horizon = 2000.0"))  # 2e6 steps: above MAX_STEPS
    suite = load_suite(str(path), allow_large=True)
    assert suite.work.max_steps == 2_000_000 and suite.work.runs == 2 and suite.work.total_steps == 4_000_000


def test_traces_larger_than_the_free_disk_are_refused(tmp_path, capsys, monkeypatch):
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(cli.shutil, "disk_usage", lambda p: usage._replace(free=1000))  # 1 kB free
    code, cap = _run(tmp_path, capsys, Case(None, [], ""))
    assert code == 2 and "2 runs" in cap.err and "1e-06 GB free" in cap.err and "--allow-large" in cap.err


@pytest.mark.parametrize("content", [b'a,b\n"1,2\n', b"\xff\xfe\x00garbage", b"", b"x,y\n1,2\n"])
def test_table_on_a_garbage_summary_is_one_line(content, tmp_path, capsys):
    (tmp_path / "summary.csv").write_bytes(content)
    code = cli.main(["table", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "summary.csv: not a lanebench summary" in err[0], err


SWEPT = with_sweep('{ heading = [-0.1, 0.1] }')
OPTIONS = {  # argv ({suite}: GOOD's file, {swept}: SWEPT's, {tmp}: a fresh folder), named
    "jobs_0": (["run", "{suite}", "--jobs", "0"], "--jobs"),
    "seeds_0": (["run", "{suite}", "--seeds", "0"], "--seeds"),
    "only_unknown": (["run", "{suite}", "--only", "nope"], "--only: no controller, scenario or run id 'nope'"),
    "unknown_shipped_suite": (["run", "papr"], "unknown suite 'papr'"),
    "missing_suite_file": (["run", "{tmp}/none.toml"], "none.toml: no such suite file"),
    "suite_is_a_folder": (["run", "{tmp}"], "no such suite file"),
    "import_missing_module": (["run", "{suite}", "--import", "no_such_module_xyz"], "import 'no_such_module_xyz'"),
    "table_no_summary": (["table", "{tmp}"], "no summary.csv"),
    "table_baseline_without_stats": (["table", "{tmp}", "--baseline", "lqr"], "--baseline: needs --stats"),
    "report_no_summary": (["report", "{tmp}"], "no summary.csv"),
    "plot_no_summary": (["plot", "{tmp}"], "no summary.csv"),
    "plot_unknown_run": (["plot", "{tmp}", "--run", "nope"], "--run: no run 'nope'"),
    "falsify_budget_0": (["falsify", "{swept}", "--budget", "0"], "--budget"),
    "falsify_seed_negative": (["falsify", "{swept}", "--seed", "-1"], "--seed"),
    "falsify_unknown_scenario": (["falsify", "{swept}", "--scenarios", "nope"], "--scenarios"),
    "falsify_unknown_controller": (["falsify", "{swept}", "--controllers", "nope"], "--controllers"),
    "falsify_no_sweep": (["falsify", "{suite}"], "sweep"),
    "falsify_jobs_0": (["falsify", "{swept}", "--jobs", "0"], "--jobs"),
    "falsify_out_empty": (["falsify", "{swept}", "--out", ""], "--out: ''"),
    "falsify_out_is_a_file": (["falsify", "{swept}", "--out", "{tmp}/afile"], "--out: "),
}


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_bad_option_is_one_line_exit_2(name, tmp_path, capsys):
    argv, named = OPTIONS[name]
    (tmp_path / "good.toml").write_text(GOOD)
    (tmp_path / "swept.toml").write_text(SWEPT)
    (tmp_path / "afile").write_text("")
    subst = {"{suite}": str(tmp_path / "good.toml"), "{swept}": str(tmp_path / "swept.toml"), "{tmp}": str(tmp_path)}
    argv = [subst.get(a, a.replace("{tmp}", str(tmp_path))) for a in argv]
    if argv[0] in ("run", "falsify") and "--out" not in argv:
        argv += ["--out", str(tmp_path / "res")]
    code = cli.main(argv)
    lines = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("lanebench: error: "), lines
    assert named in lines[0], lines[0]
    assert not (tmp_path / "res").exists() and not (tmp_path / "o").exists()  # refused before writing
