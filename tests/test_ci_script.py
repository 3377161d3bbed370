""".ci/run runs the README's test command verbatim and nothing else."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_commands() -> list[str]:
    """The first line of each ```bash block under "## The two commands"."""
    section = (ROOT / "README.md").read_text().split("## The two commands", 1)[1].split("\n## ", 1)[0]
    return [block.split("\n", 1)[0] for block in section.split("```bash\n")[1:]]


def test_ci_runs_the_readme_test_command_verbatim():
    install_and_run, install_and_test = readme_commands()
    assert install_and_run.endswith("lanebench run") and install_and_test.endswith("python -m pytest -q")
    commands = [line for line in (ROOT / ".ci" / "run").read_text().splitlines()
                if line and not line.startswith(("#", "set ", "cd "))]
    assert commands == [install_and_test]
