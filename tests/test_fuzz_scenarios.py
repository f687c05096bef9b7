"""Fuzzing what a user can hand omniform: scenario field values, ``--set`` strings, file bytes.

For every input the outcome must be either a clean :class:`ScenarioError` naming the field (or
the override, or the file), or a scenario that runs and whose outputs are strictly valid JSON.
Any other exception fails the test. Examples are derandomised, so CI runs the same cases every
time; ``OMNIFORM_FUZZ_EXAMPLES=N`` runs N per test instead, and ``OMNIFORM_FUZZ_REPORT=FILE``
writes the tally of outcomes (tried / clean) as JSON.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from fuzzing import FuzzSuite, hostile_values, leaves, set_at
from omniform.files import dumps_json
from omniform.scenarios import ScenarioError, load_scenario, scenario_path, validate_scenario

SUITE = FuzzSuite("OMNIFORM_FUZZ")
_settings, _tally, _report = SUITE.settings, SUITE.tally, SUITE.report_fixture()
PAPER_TEXT = scenario_path("paper-sim").read_text()
BASE = load_scenario("paper-sim", ["duration=0.3"]).to_dict()


PATHS = sorted(set(leaves(BASE)) - {("sensor", "kind"), ("sensor", "vision")})
NASTY = ["1/0", "10**400", "9**9**9", "sqrt(-1)", "(-8)**0.5", "1e400", "-1e400", "nan", "inf",
         "pi/0", "2*pi", "1" * 400, "+".join(["1"] * 1500), "e**e**e**e", "[", "{a: 1}", "", " ",
         "\x00", "[/x]", "__import__('os')", "true", "0x10", "1_000", "-0.0", "1e-320"]
VALUES = hostile_values(NASTY, 10.0, 4)
def _named(message: str, path) -> bool:
    words = [p for p in path if not p.isdigit()]
    return any(w in message for w in words) or "GiB" in message


def _strict(text: str):
    return json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(AssertionError(c)))


def _run_and_check(sc) -> str:
    """Run ``sc`` briefly; every JSON output must be strict. Returns the outcome's name."""
    from omniform.observability.monitor import monitor_run_dir
    from omniform.simulation import simulate

    res = simulate(sc, trials=min(sc.trials, 2))
    with tempfile.TemporaryDirectory() as d:
        res.save(d)
        monitor_run_dir(d)
        for name in ("summary.json", "extra.json", "observability.json"):
            _strict((Path(d) / name).read_text())
    _strict(dumps_json(res.summary()))
    return "ran, diverged (flagged)" if res.summary()["health"]["diverged"] else "ran"


@pytest.fixture
def small_budget(monkeypatch):
    # runs the fuzzer finds valid stay short: anything bigger is refused by the size check
    monkeypatch.setenv("OMNIFORM_MEMORY_LIMIT", "0.002")


@pytest.mark.slow
@_settings(40)
@given(path=st.sampled_from(PATHS), value=VALUES)
def test_fuzz_field_values(small_budget, path, value):
    data = json.loads(json.dumps(BASE))
    set_at(data, path, value)
    try:
        sc = validate_scenario(data, "fuzz")
        outcome = _run_and_check(sc)
    except ScenarioError as exc:
        assert _named(str(exc), path), (path, value, str(exc))
        outcome = "refused, field named"
    _tally("field values", outcome)


@_settings(150)
@given(path=st.sampled_from(PATHS), value=VALUES)
def test_fuzz_field_values_through_set(path, value):
    try:
        raw = yaml.safe_dump(value, default_flow_style=True).strip().removesuffix("...").strip()
    except yaml.YAMLError:
        raw = str(value)
    item = f"{'.'.join(path)}={raw}"
    try:
        load_scenario("paper-sim", ["duration=0.3", item])
        outcome = "valid"
    except ScenarioError as exc:
        assert "--set" in str(exc) and _named(str(exc), path), (item, str(exc))
        outcome = "refused, override named"
    _tally("--set values", outcome)


SET_TEXT = st.text(alphabet=st.characters(codec="utf-8", exclude_categories=["Cs"]), max_size=40)


@_settings(200)
@given(key=st.one_of(st.sampled_from([".".join(p) for p in PATHS]), SET_TEXT), value=SET_TEXT,
       eq=st.booleans())
def test_fuzz_set_strings(key, value, eq):
    item = f"{key}={value}" if eq else key + value
    try:
        load_scenario("paper-sim", [item])
        outcome = "valid"
    except ScenarioError as exc:
        assert "--set" in str(exc) or "invalid override" in str(exc) or key.split(".")[0] in str(exc), \
            (item, str(exc))
        outcome = "refused"
    _tally("--set strings", outcome)


def _mutate(data: bytes, draw_ops) -> bytes:
    b = bytearray(data)
    for pos, op, byte in draw_ops:
        pos = pos % (len(b) + 1)
        if op == 0 and b:
            b[min(pos, len(b) - 1)] = byte
        elif op == 1:
            b.insert(pos, byte)
        elif op == 2 and b:
            del b[min(pos, len(b) - 1)]
    return bytes(b)


FILE_BYTES = st.one_of(
    st.binary(max_size=2000),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 2), st.integers(0, 255)), min_size=1,
             max_size=8).map(lambda ops: _mutate(PAPER_TEXT.encode(), ops)),
    st.lists(st.integers(0, 200), max_size=6).map(
        lambda drop: "\n".join(l for i, l in enumerate(PAPER_TEXT.splitlines()) if i not in drop).encode()),
    st.sampled_from(["utf-16", "utf-32", "latin-1", "utf-8-sig"]).map(
        lambda enc: PAPER_TEXT.replace("paper-sim", "papér").encode(enc)),
)


@_settings(200)
@given(data=FILE_BYTES)
def test_fuzz_file_bytes(data):
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "fuzzed.yaml"
        path.write_bytes(data)
        try:
            load_scenario(str(path))
            outcome = "valid"
        except ScenarioError as exc:
            text = str(exc)
            assert "fuzzed.yaml" in text or "--set" in text, text
            assert len(text) < 5000
            outcome = "refused, file named"
    _tally("file bytes", outcome)


def test_fuzz_base_runs_clean(small_budget):
    """The fuzzed scenarios start from one that runs (so 'ran' outcomes are reachable)."""
    assert _run_and_check(validate_scenario(json.loads(json.dumps(BASE)), "fuzz")) == "ran"
    assert np.isfinite(BASE["duration"])
