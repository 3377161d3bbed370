"""Controller-parameter sweeps: a ``sweep`` table on a [[controllers]] row expands into one row per grid point."""

import pytest

from lanebench import controllers
from lanebench.compare.suite import SuiteError, load_suite
from suite_text import suite_toml

SCENARIO = """
[[scenarios]]
id = "ellipse"
reference = { kind = "ellipse", r1 = 1.3, r2 = 1.0, omega = 0.8 }
lane_half_width = 0.2
x0 = [1.1, 0.2, 0.0]
"""
HEAD = suite_toml("cs", SCENARIO, seeds=2)  # rows lqr, lqr_20hz
SWEPT = """[[controllers]]
id = "adp"
kind = "et_adp"
probing = "none"
sweep = { gamma = [0.00025, 0.004], basis = ["frame_poly", "even_poly"], cbf = [false] }
"""
TAIL = ""
GRID = [(0.00025, "frame_poly"), (0.00025, "even_poly"), (0.004, "frame_poly"), (0.004, "even_poly")]


def _load(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return load_suite(str(path))


def test_sweep_expands_into_one_row_per_grid_point(tmp_path):
    suite = _load(tmp_path, HEAD + SWEPT + TAIL)
    ids = [cid for cid, _ in suite.controllers]
    assert ids == ["lqr", "lqr_20hz"] + [f"adp[gamma={g},basis={b},cbf=false]" for g, b in GRID]
    for (cid, spec), (g, b) in zip(suite.controllers[2:], GRID):
        assert spec == controllers.make("et_adp", probing="none", gamma=g, basis=b, cbf=False).resolved()
    assert len(suite.runs()) == 6 * 2


def test_swept_rows_have_the_run_ids_of_the_same_rows_written_out(tmp_path):
    explicit = "".join(f'[[controllers]]\nid = "adp[gamma={g},basis={b},cbf=false]"\nkind = "et_adp"\nprobing = "none"\n'
                       f'gamma = {g}\nbasis = "{b}"\ncbf = false\n' for g, b in GRID)
    swept = _load(tmp_path, HEAD + SWEPT + TAIL, "a.toml").runs()
    written = _load(tmp_path, HEAD + explicit + TAIL, "b.toml").runs()
    assert [(r.run_id, r.seed) for r in swept] == [(r.run_id, r.seed) for r in written]
    assert len({r.run_id for r in swept}) == len(swept)


def test_adding_a_sweep_row_keeps_the_other_run_ids(tmp_path):
    before = {(r.controller_id, r.seed): r.run_id for r in _load(tmp_path, HEAD + TAIL, "a.toml").runs()}
    after = {(r.controller_id, r.seed): r.run_id for r in _load(tmp_path, HEAD + SWEPT + TAIL, "b.toml").runs()}
    assert before == {k: v for k, v in after.items() if not k[0].startswith("adp[")}


@pytest.mark.parametrize("sweep,field,message", [
    ("{ gamma = [] }", "sweep.gamma", "non-empty list"),
    ("{ gamma = 0.001 }", "sweep.gamma", "non-empty list"),
    ("{ probing = [\"input\"] }", "sweep.probing", "also set on the row"),
    ("{ gamma = [0.001, 0.001] }", "sweep.gamma", "repeated values"),
    ("{ kind = [\"lqr\"] }", "sweep.kind", "cannot be swept"),
    ("{ gama = [0.001] }", "gama", "did you mean"),
    ("{ gamma = [-1.0] }", "gamma", "positive"),
    ("[0.001]", "sweep", "non-empty table"),
])
def test_bad_sweeps_name_file_row_field_and_value(tmp_path, sweep, field, message):
    row = f'[[controllers]]\nid = "adp"\nkind = "et_adp"\nprobing = "none"\nsweep = {sweep}\n'
    with pytest.raises(SuiteError) as info:
        _load(tmp_path, HEAD + row)
    text = str(info.value)
    assert "s.toml" in text and "controllers[2]" in text and field in text and message in text, text


def test_sweep_ids_must_not_collide(tmp_path):
    row = '[[controllers]]\nid = "lqr[rate=1]"\nkind = "lqr"\n[[controllers]]\nid = "lqr"\nkind = "lqr"\nsweep = { knots = [8] }\n'
    text = HEAD.replace('id = "lqr"\nkind = "lqr"\n', 'id = "x"\nkind = "lqr"\n')
    suite = _load(tmp_path, text + row)
    assert [c for c, _ in suite.controllers] == ["x", "lqr_20hz", "lqr[rate=1]", "lqr[knots=8]"]
    dup = '[[controllers]]\nid = "lqr[knots=8]"\nkind = "lqr"\n'
    with pytest.raises(SuiteError, match="used twice"):
        _load(tmp_path, text + row + dup)
