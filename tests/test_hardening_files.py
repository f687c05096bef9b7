"""Files a user gives that cannot be read: a clear message naming the file, never a traceback
or a hang (scenario files, saved runs, model files, campaign batches)."""

from __future__ import annotations

import codecs
import os
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.files import FileError, dumps_json, load_yaml, parse_yaml, read_text
from omniform.scenarios import ScenarioError, load_scenario, scenario_path

runner = CliRunner()
PAPER = scenario_path("paper-sim").read_text()


def _hostile_files(tmp_path):
    """Name -> (path, words the message must contain)."""
    cases = {}

    def write(name, data: bytes, *words):
        p = tmp_path / name
        p.write_bytes(data)
        cases[name] = (p, words)

    write("binary.yaml", bytes(range(256)) * 4, "binary")
    write("utf16.yaml", PAPER.encode("utf-16"), "UTF-16")
    write("utf32.yaml", PAPER.encode("utf-32"), "UTF-32")
    write("latin1.yaml", PAPER.replace("paper-sim", "papér-sim").encode("latin-1"), "not UTF-8", "line")
    laughs = "a: &a [x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n"
        for p, c in zip("abcdefgh", "bcdefghi"))
    write("laughs.yaml", laughs.encode(), "anchors")
    write("alias.yaml", (PAPER + "\nextra: *nothing\n").encode(), "not valid YAML")
    write("deep.yaml", ("a: " + "[" * 5000 + "]" * 5000 + "\n").encode(), "nest")
    write("duplicate.yaml", (PAPER + "\ntrials: 3\n").encode(), "duplicate key 'trials'")
    write("empty.yaml", b"", "mapping")
    write("list.yaml", b"- 1\n- 2\n", "mapping")
    write("syntax.yaml", b"name: [unclosed\n", "not valid YAML", "line")
    big_int = PAPER.replace("trials: 15", "trials: " + "9" * 5000)
    write("bigint.yaml", big_int.encode(), "5000 digits", "line")
    (tmp_path / "adir.yaml").mkdir()
    cases["adir.yaml"] = (tmp_path / "adir.yaml", ("directory",))
    os.mkfifo(tmp_path / "fifo.yaml")
    cases["fifo.yaml"] = (tmp_path / "fifo.yaml", ("FIFO",))
    return cases


def test_hostile_scenario_files_get_a_message_naming_the_file(tmp_path):
    for name, (path, words) in _hostile_files(tmp_path).items():
        t0 = time.perf_counter()
        r = runner.invoke(app, ["scenario", "check", str(path)])
        assert time.perf_counter() - t0 < 20, name  # bounded: no expansion, no hang
        assert r.exit_code == EXIT_BAD_INPUT, (name, r.output)
        assert "Traceback" not in r.output and r.exception is None or isinstance(r.exception, SystemExit)
        text = " ".join(r.output.split())
        assert name in text, (name, text)
        for w in words:
            assert w in text, (name, w, text)
        assert len(text) < 2000, (name, len(text))  # never the expanded input echoed


def test_utf8_bom_is_accepted(tmp_path):
    p = tmp_path / "bom.yaml"
    p.write_bytes(codecs.BOM_UTF8 + PAPER.encode())
    assert load_scenario(str(p)).name == "paper-sim"


def test_unreadable_file_is_named(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root reads any file")
    p = tmp_path / "locked.yaml"
    p.write_text(PAPER)
    p.chmod(0)
    with pytest.raises(ScenarioError, match="locked.yaml.*permission denied"):
        load_scenario(str(p))


def test_yaml_loader_refuses_duplicates_aliases_depth():
    with pytest.raises(FileError, match="duplicate key 'a'"):
        parse_yaml("a: 1\nb: 2\na: 3\n", "x")
    with pytest.raises(FileError, match="anchors"):
        parse_yaml("a: &x 1\nb: *x\n", "x")
    with pytest.raises(FileError, match="nesting deeper"):
        parse_yaml("[" * 40 + "]" * 40, "x")
    assert parse_yaml("a: [1, {b: 2}]", "x") == {"a": [1, {"b": 2}]}


def test_read_text_reasons(tmp_path):
    with pytest.raises(FileError, match="no such file"):
        read_text(tmp_path / "missing.txt", "log")
    (tmp_path / "nul.txt").write_bytes(b"abc\x00def")
    with pytest.raises(FileError, match="nul.txt: is binary"):
        read_text(tmp_path / "nul.txt", "log")
    with pytest.raises(FileError, match="is a directory"):
        load_yaml(tmp_path, "scenario")


@pytest.mark.parametrize("damage", ["zero", "truncated", "garbage", "text-yaml", "no-scenario"])
def test_damaged_saved_run_is_named(tmp_path, damage):
    out = tmp_path / "run"
    r = runner.invoke(app, ["simulate", "--set", "duration=0.5", "-n", "1", "-o", str(out),
                            "--no-figures", "--no-log", "-q"])
    assert r.exit_code == 0, r.output
    ts = out / "timeseries.npz"
    if damage == "zero":
        ts.write_bytes(b"")
    elif damage == "truncated":
        ts.write_bytes(ts.read_bytes()[:1000])
    elif damage == "garbage":
        ts.write_bytes(os.urandom(5000))
    elif damage == "text-yaml":
        (out / "scenario.yaml").write_bytes(b"\xff\xfe" + "name: x".encode("utf-16-le"))
    else:
        (out / "scenario.yaml").unlink()
    r = runner.invoke(app, ["plot", str(out)])
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    assert "timeseries.npz" in r.output or "scenario.yaml" in r.output
    r = runner.invoke(app, ["log", str(out)])
    assert r.exit_code == EXIT_BAD_INPUT, r.output


def test_model_file_that_is_not_python_text(tmp_path):
    bad = tmp_path / "model.py"
    bad.write_bytes("states = 1\n".encode("utf-16"))
    r = runner.invoke(app, ["observability", "--model", str(bad)])
    assert r.exit_code == EXIT_BAD_INPUT, r.output
    assert "model.py" in r.output and "UTF-16" in r.output


def test_strict_json_writer():
    text = dumps_json({"a": float("nan"), "b": [np.inf, -np.inf, 1.5], "c": np.float32(2),
                       "d": np.arange(2), "e": True})
    assert "NaN" not in text and "Infinity" not in text
    import json

    assert json.loads(text) == {"a": None, "b": [None, None, 1.5], "c": 2.0, "d": [0, 1], "e": True}
