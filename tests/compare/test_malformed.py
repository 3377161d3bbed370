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
    "grid_absurd": Case(with_sweep("{ heading = [%s], offset = [%s] }" % (", ".join(["0.1"] * 400),
                                                                           ", ".join(["0.0"] * 400))), [],
                        "sweep' = 'grid'"),  # 160000 cases x 2 controllers
}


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
    # 1e8 seeds x 1 scenario x 2 controllers; 0.5 s / 1 ms = 500 steps; 89 bytes per step before compression
    assert "200000000 runs" in cap.err and "100000000000 steps in all" in cap.err and "8.9e+03 GB" in cap.err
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
