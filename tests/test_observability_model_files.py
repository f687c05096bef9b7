"""Model files for ``omniform observability --model`` are Python and run as Python: every way
such a file can fail ends as bad input (exit 3) with the file's own message, never a traceback,
a hang or a silent success. A small fuzz of mutated valid files besides."""

import json

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from omniform.cli.observability import register

GOOD = "import sympy as sp\nx, v = sp.symbols('x v')\nstates = [x, v]\ninputs = []\nf = [v, 0]\nh = [x]\n"


def _app():
    app = typer.Typer()
    register(app)

    @app.command("noop")
    def noop():
        pass

    return app


def _run(tmp_path, body, *extra):
    p = tmp_path / "m.py"
    p.write_text(body)
    return CliRunner().invoke(_app(), ["observability", "--model", str(p),
                                       "--symbolic-budget", "0", *extra])


CASES = [
    ("raise RuntimeError('my own message')\n", "my own message"),
    ("import sys\nsys.exit(4)\n", "sys.exit(4)"),
    ("import module_that_does_not_exist\n", "module_that_does_not_exist"),
    (GOOD.replace("h = [x]", "h = ['x + 1']"), "not a sympy expression"),
    (GOOD.replace("h = [x]", "h = [object()]"), "not a sympy expression"),
    (GOOD.replace("f = [v, 0]", "f = [v, True]"), "boolean"),
    (GOOD.replace("states = [x, v]", "states = [x, x]"), "listed twice"),
    (GOOD.replace("inputs = []", "inputs = [x]"), "also states"),
    (GOOD.replace("h = [x]", "h = [x]\nunknown_parameters = [x]"), "unknown_parameters"),
    (GOOD.replace("h = [x]", "h = [x / 0]"), "not finite"),
    (GOOD.replace("h = [x]", "h = [x]\nexperiments = 0"), "experiments"),
    (GOOD.replace("h = [x]", "h = [x]\ninput_assumption = 'sometimes'"), "input_assumption"),
    (GOOD.replace("h = [x]", "h = [x]\ncases = {'c': 3}"), "cases"),
    ("import os\nos._exit(0)\n", "ended its process"),
    ("x = (\n", "SyntaxError"),
]


@pytest.mark.parametrize("body, needle", CASES)
def test_a_failing_model_file_is_bad_input_with_its_message(tmp_path, body, needle):
    res = _run(tmp_path, body)
    assert res.exit_code == 3, res.output
    assert needle in res.output
    assert "Traceback" not in res.output


@pytest.mark.parametrize("body", ["while True:\n    pass\n", "import time\ntime.sleep(60)\n"])
def test_a_model_file_that_loops_or_sleeps_is_stopped(tmp_path, body):
    res = _run(tmp_path, body, "--model-timeout", "1")
    assert res.exit_code == 3 and "did not finish within 1 s" in res.output


def test_printing_does_not_spoil_the_json(tmp_path):
    res = _run(tmp_path, "print('hello from the file')\n" + GOOD, "--json")
    assert res.exit_code == 0
    data = json.loads(res.stdout)
    assert data["assumptions"]["inputs"] == "generic" and data["generic_rank"] == 2


def test_help_says_model_files_are_python():
    res = CliRunner().invoke(_app(), ["observability", "--help"])
    assert "Python" in res.output and "run only files" in " ".join(res.output.split())


@pytest.mark.parametrize("seed", range(12))
def test_fuzz_mutated_model_files_never_trace_back(tmp_path, seed):
    """Random mutations of a valid file (deleted lines, swapped names, junk values): the
    command ends with 0 or 3, never a traceback or another code."""
    rng = np.random.default_rng(seed)
    lines = GOOD.splitlines()
    junk = ["None", "[]", "{}", "'x'", "1e309", "float('nan')", "[x, [v]]", "sp.oo", "lambda: 0",
            "sp.Matrix([[x, v]])", "-1", "(x,)"]
    for _ in range(int(rng.integers(1, 3))):
        i = int(rng.integers(2, len(lines)))
        kind = int(rng.integers(0, 3))
        if kind == 0:
            lines[i] = ""
        elif kind == 1:
            name = lines[i].split("=")[0].strip()
            lines[i] = f"{name} = {junk[int(rng.integers(0, len(junk)))]}"
        else:
            lines.append(f"{['cases', 'sample_ranges', 'input_derivatives', 'known_initial', 'unknown_inputs'][int(rng.integers(0, 5))]} = {junk[int(rng.integers(0, len(junk)))]}")
    res = _run(tmp_path, "\n".join(lines) + "\n")
    assert res.exit_code in (0, 3), res.output
    assert "Traceback" not in res.output


def test_the_runner_behind_the_command_is_public(tmp_path):
    """``omniform.observability.load_model_file``: the model and its cases of a good file, the
    file's own message as a ModelFileError for a bad one, the time limit."""
    from omniform.observability import ModelFileError, load_model_file

    good = tmp_path / "good.py"
    good.write_text(GOOD)
    model, cases = load_model_file(good)
    assert [str(s) for s in model.states] == ["x", "v"] and cases == {}
    bad = tmp_path / "bad.py"
    bad.write_text("raise RuntimeError('my own message')\n")
    with pytest.raises(ModelFileError, match="bad.py.*my own message"):
        load_model_file(bad)
    slow = tmp_path / "slow.py"
    slow.write_text("import time\ntime.sleep(60)\n")
    with pytest.raises(ModelFileError, match="did not finish within 0.5 s"):
        load_model_file(slow, timeout=0.5)
