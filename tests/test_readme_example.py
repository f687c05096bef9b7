"""The README's "From Python" example runs as written."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _example() -> str:
    text = README.read_text()
    section = text.split("\n## From Python\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the section holds one complete example"
    return blocks[0]


@pytest.mark.slow
def test_from_python_example_runs_as_written(tmp_path):
    code = _example()
    (tmp_path / "example.py").write_text(code)
    r = subprocess.run([sys.executable, "example.py"], cwd=tmp_path, capture_output=True, text=True, timeout=560)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "(5, 2001, 2, 3)"  # duration 20 s at T_c = 10 ms
    assert [re.search(r"straight|arc", ln).group() for ln in lines[1:4]] == ["straight", "arc", "straight"]
    run = tmp_path / "runs" / "from-python"
    assert {"timeseries.npz", "summary.json", "fig4a_trajectories.png", "fig4b_nees.png"} <= {p.name for p in run.iterdir()}
    # the saved run is one the command line reads
    from typer.testing import CliRunner

    from omniform.cli import app

    assert CliRunner().invoke(app, ["plot", str(run), "-q"]).exit_code == 0


def test_the_example_uses_the_top_level_names():
    import omniform

    for name in re.findall(r"omniform\.(\w+)", _example()):
        assert name in omniform.__all__ and getattr(omniform, name) is not None
