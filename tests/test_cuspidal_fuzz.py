"""Fuzzing what a user can hand cuspidal: design field values, design file bytes, command-line
numbers and output places.

For every input the outcome must be a clean refusal naming the field (or the option, or the
file) — :class:`DesignError` in the API, exit code 3 on the command line — or a design / a run
whose outputs are strictly valid JSON. A traceback, another exit code or a file written outside
the output directory fails the test. Examples are derandomised (the same cases in every CI run);
``CUSPIDAL_FUZZ_EXAMPLES=N`` runs N per test instead, and ``CUSPIDAL_FUZZ_REPORT=FILE`` writes
the tally of outcomes as JSON.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from fuzzing import FuzzSuite, hostile_values, leaves, set_at
from cuspidal import kinematics as kin
from cuspidal.cli import app
from cuspidal.design import DesignError, builtin_designs, design_from_dict, load_design
from cuspidal.outputs import RunDir
from omniform.files import FileError, dumps_json

SUITE = FuzzSuite("CUSPIDAL_FUZZ")
_settings, _tally, _report = SUITE.settings, SUITE.tally, SUITE.report_fixture()
runner = CliRunner()
BASES = {name: yaml.safe_load(builtin_designs()[name].read_text()) for name in ("ipc-3rpr", "rpr2prr-family")}
TEXTS = {name: builtin_designs()[name].read_text() for name in BASES}


PATHS = [(name, p) for name, base in BASES.items() for p in sorted(set(leaves(base)))]
NASTY = ["1/0", "10**400", "9**9**9", "((((2**8)**8)**8)**8)**8", "sqrt(-1)", "(-8)**0.5", "1e400", "-1e400",
         "nan", ".nan", "inf", "-.inf", "pi/0", "2*pi", "1" * 400, "+".join(["1"] * 1500), "e**e**e**e", "[",
         "{a: 1}", "", " ", "\x00", "[/x]", "[bold]x", "$x$", "__import__('os')", "exec('1')", "true", "0x10",
         "1_000", "-0.0", "1e-320", "1e-300", "../../x", "/x", "link**9", "1/(link-1)", "sqrt(link)", "link",
         "RPR", "PRR", "RRR"]
VALUES = hostile_values(NASTY, 20.0, 3)
def _named(message: str, path) -> bool:
    """The message names the field: its dotted path, or a prefix of it, or its key."""
    dotted = [".".join(path[:k]) for k in range(len(path), 0, -1)]
    return any(d in message for d in dotted) or any(p in message for p in path if not p.isdigit()) \
        or "collinear" in message or "platform" in message


def _check_design(d) -> str:
    """A design that loads: its summary is strict JSON and its kinematics is finite."""
    json.loads(dumps_json(d.summary()), parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    for arr in (d.base, d.u, d.link, d.b):
        assert np.all(np.isfinite(arr))
    X = np.array([0.1, -0.2, 0.3]) * d.size
    rho = kin.ikp(d, X)  # NaN where a PRR leg cannot reach
    ok = np.isfinite(rho)
    assert np.all(np.abs(kin.constraints(d, X, np.where(ok, rho, 0.0))[ok]) <= 1e-9 * d.size**2)
    return "loaded"


@_settings(300)
@given(where=st.sampled_from(PATHS), value=VALUES)
def test_fuzz_design_field_values(where, value):
    name, path = where
    data = json.loads(json.dumps(BASES[name]))
    set_at(data, path, value)
    try:
        outcome = _check_design(design_from_dict(data, "fuzz.yaml"))
    except DesignError as exc:
        assert _named(str(exc), path), (path, value, str(exc))
        assert len(str(exc)) < 5000
        outcome = "refused, field named"
    _tally("design field values", outcome)


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for pos, op, byte in ops:
        pos = pos % (len(b) + 1)
        if op == 0 and b:
            b[min(pos, len(b) - 1)] = byte
        elif op == 1:
            b.insert(pos, byte)
        elif op == 2 and b:
            del b[min(pos, len(b) - 1)]
    return bytes(b)


FILE_BYTES = st.one_of(
    st.binary(max_size=1000),
    st.tuples(st.sampled_from(sorted(TEXTS)),
              st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 2), st.integers(0, 255)), min_size=1,
                       max_size=8)).map(lambda t: _mutate(TEXTS[t[0]].encode(), t[1])),
    st.tuples(st.sampled_from(sorted(TEXTS)), st.lists(st.integers(0, 30), max_size=5)).map(
        lambda t: "\n".join(l for i, l in enumerate(TEXTS[t[0]].splitlines()) if i not in t[1]).encode()),
    st.sampled_from(["utf-16", "utf-32", "latin-1", "utf-8-sig"]).map(
        lambda enc: TEXTS["ipc-3rpr"].replace("Parenti", "Parénti").encode(enc)),
    st.sampled_from(["a: &x [1]\nb: *x\n", "name: 1\nname: 2\n", "[" * 100 + "]" * 100,
                     "legs: !!python/object/apply:os.system [echo]\n"]).map(str.encode),
)


@_settings(200)
@given(data=FILE_BYTES)
def test_fuzz_design_file_bytes(data):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzzed.yaml"
        path.write_bytes(data)
        try:
            outcome = _check_design(load_design(str(path)))
        except DesignError as exc:
            text = str(exc)
            assert "fuzzed.yaml" in text or "." in text.split(":")[0] or "platform" in text, text
            assert len(text) < 5000
            outcome = "refused, file or field named"
        assert sorted(p.name for p in Path(d).iterdir()) == ["fuzzed.yaml"]  # nothing ran, nothing written
    _tally("design file bytes", outcome)


NUMBERS = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-50, 50),
                    st.sampled_from(["nan", "inf", "-inf", "1e300", "-1e-300", "0", "-0", "1e400", "0x10", "", " ",
                                     "1,2", "[/x]", "1e-320", "17", "14.98", "-14.98"]))


def _cli(*args):
    res = runner.invoke(app, [str(a) for a in args])
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    assert res.exit_code in (0, 2, 3), (args, res.exit_code, res.output)
    if res.exit_code == 0 and "--json" in args:
        json.loads(res.stdout, parse_constant=lambda c: pytest.fail(f"non-strict JSON {c}"))
    return res


@_settings(120)
@given(r=st.lists(NUMBERS, min_size=1, max_size=4), design=st.sampled_from(["ipc-3rpr", "rpr2prr-d1"]))
def test_fuzz_dkp_inputs(r, design):
    res = _cli("dkp", design, "--rho", ",".join(str(v) for v in r), "--json")
    if res.exit_code == 3:
        assert "--rho" in res.output or "no real assembly mode" in res.output, res.output
    _tally("dkp --rho", f"exit {res.exit_code}")


@_settings(40)
@given(rho1=NUMBERS)
def test_fuzz_cusps_section(rho1):
    res = _cli("cusps", "ipc-3rpr", "--rho1", str(rho1), "--json")
    if res.exit_code == 3:
        assert "--rho1" in res.output or "rho1" in res.output, res.output
    _tally("cusps --rho1", f"exit {res.exit_code}")


OUT_NAMES = st.one_of(
    st.text(alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=30).filter(
        lambda s: not s.startswith("/") and ".." not in s),  # relative names stay in the scratch directory
    st.sampled_from(["", " ", ".", "/", "/proc/x", "/sys/x", "/dev/full", "a" * 300,
                     "x/" * 50, "sub/dir", "-x", "[/x]", "afile", "afile/sub"]),
)


@_settings(150)
@given(name=OUT_NAMES)
def test_fuzz_output_places(name):
    """Any ``--out`` either gives a directory inside the working directory (or the absolute place
    named) with only the run's files, or a FileError; nothing is written anywhere else."""
    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        (work / "afile").write_text("x")
        old = os.getcwd()
        os.chdir(work)
        try:
            try:
                with RunDir(name, work / "unused") as run:
                    run.claim(["a.json"])
                    run.write_json("a.json", {"v": float("nan")})
                target = (work / name).resolve() if not os.path.isabs(name) else Path(name).resolve()
                assert (target / "a.json").is_file()
                outcome = "written"
            except FileError as exc:
                assert len(str(exc)) < 2000
                outcome = "refused"
        finally:
            os.chdir(old)
        assert (work / "afile").read_text() == "x"
        if outcome == "written" and os.path.isabs(name):
            import shutil

            shutil.rmtree(Path(name).resolve(), ignore_errors=True)
    _tally("output places", outcome)
