"""One import root: ``lanebench`` works from a folder whose own ``controllers/``, ``plants/``,
``compare/`` and ``bench/`` packages would shadow generic top-level names."""

import json
import subprocess
import sys

import lanebench


def test_version_is_the_distribution_version():
    from importlib import metadata
    assert lanebench.__version__ == metadata.version("lanebench")
    proc = subprocess.run([sys.executable, "-m", "lanebench", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == f"lanebench {lanebench.__version__}"


def test_user_packages_in_the_working_directory_do_not_shadow_lanebench(tmp_path):
    for name in ("controllers", "plants", "compare", "bench"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(f"raise ImportError('the user\\'s own {name} package')\n")
    code = ("from lanebench.compare import load_suite; s = load_suite('paper'); "
            "print(len(s.runs()))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout) > 0
    out = tmp_path / "results"
    proc = subprocess.run([sys.executable, "-m", "lanebench", "run", "paper", "--only", "lqr_20hz", "--jobs", "1",
                           "--out", str(out)], cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    records = [json.loads(p.read_text()) for p in (out / "runs").glob("*.json")]
    assert [r["status"] for r in records] == ["ok"]
    assert records[0]["controller_id"] == "lqr_20hz"


def test_data_flows_one_way_plants_controllers_compare():
    """plants imports nothing else of lanebench, controllers nothing of compare (so the kit lives in compare)."""
    import ast
    from pathlib import Path

    import lanebench.controllers
    import lanebench.plants

    forbidden = {lanebench.plants: ("lanebench.controllers", "lanebench.compare"),
                 lanebench.controllers: ("lanebench.compare",)}
    for package, banned in forbidden.items():
        files = list(Path(package.__file__).parent.glob("*.py"))
        assert len(files) > 3
        for path in files:
            for node in ast.walk(ast.parse(path.read_text())):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                         else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                bad = [n for n in names if n.startswith(banned)]
                assert not bad, f"{path.name} imports {bad[0]}"
