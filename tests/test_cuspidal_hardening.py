"""cuspidal against hostile or careless input: design files, numbers, output places, interrupts.

Each class of failure is tested through its mechanism: the reading layer (omniform.files), the
bounded expression grammar, the bounds on inputs, the owned output directory (RunDir over
omniform.files.OutputDir), strict JSON, plain-text messages and the interrupt handling.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

import cuspidal
from cuspidal.cli import app
from cuspidal.design import DesignError, builtin_designs, load_design
from cuspidal.outputs import CLAIMS, RunDir, default_out, safe_component
from omniform.files import MANIFEST, FileError

runner = CliRunner()
SRC = str(Path(cuspidal.__file__).resolve().parents[1])


def _run(*args, cwd=None):
    old = os.getcwd()
    if cwd is not None:
        os.chdir(cwd)
    try:
        res = runner.invoke(app, [str(a) for a in args])
    finally:
        os.chdir(old)
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    return res


def _strict(text: str):
    return json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(AssertionError(f"non-strict JSON {c}")))


def _ipc() -> dict:
    return yaml.safe_load(builtin_designs()["ipc-3rpr"].read_text())


def _write(tmp_path, data, name="d.yaml") -> str:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return str(p)


# --------------------------------------------------------------------------- reading designs
@pytest.mark.parametrize("path, needle", [
    ("/proc/self/mem", "cannot be read"),
    ("/dev/zero", "not a regular file"),
    ("/tmp", "is a directory"),
    ("x" * 5000, "too long"),
    ("a/" + "y" * 300 + "/d.yaml", "too long"),
    ("a\x00b", "NUL"),
    ("no/such/file.yaml", "no design"),
])
def test_unreadable_paths_are_refused_with_the_reason(path, needle):
    with pytest.raises(DesignError, match=needle):
        load_design(path)


@pytest.mark.parametrize("text, needle", [
    ("a: &a [1, 2]\nb: *a\n", "anchors"),
    ("[" * 200 + "]" * 200, "nesting"),
    ("name: x\nname: y\n", "duplicate key"),
    ("name: !!python/object:os.system x\n", "constructor"),
])
def test_yaml_layer_refuses_aliases_depth_duplicates_and_tags(tmp_path, text, needle):
    with pytest.raises(DesignError, match=needle):
        load_design(_write(tmp_path, text))


def test_large_and_binary_design_files_are_refused(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text("# " + "x" * (2 << 20) + "\n")
    with pytest.raises(DesignError, match="too large"):
        load_design(str(big))
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"name: \x00\x01")
    with pytest.raises(DesignError, match="binary"):
        load_design(str(binary))
    utf16 = tmp_path / "u16.yaml"
    utf16.write_bytes("name: x\n".encode("utf-16"))
    with pytest.raises(DesignError, match="UTF-16"):
        load_design(str(utf16))


@pytest.mark.parametrize("where, value, needle", [
    (("platform", 1, 0), "((((((((((2**8)**8)**8)**8)**8)**8)**8)**8)**8)**8)", "platform.1"),
    (("platform", 1, 0), 1e-300, "platform.1"),
    (("platform", 1, 0), "1/3**8/7", None),  # a fine rational: loads
    (("examples", "rho1"), float("inf"), "examples.rho1"),
    (("examples", "rho1"), True, "examples.rho1"),
    (("rho1_range", 1), 1e300, "rho1_range.1"),
    (("name",), "bad\nname", "name"),
    (("name",), "x" * 500, "name"),
])
def test_design_values_bounded_and_named(tmp_path, where, value, needle):
    data = _ipc()
    node = data
    for k in where[:-1]:
        node = node[k]
    node[where[-1]] = value
    path = _write(tmp_path, data)
    if needle is None:
        load_design(path)
        return
    t0 = time.process_time()
    with pytest.raises(DesignError, match=needle.replace(".", r"\.")):
        load_design(path)
    assert time.process_time() - t0 < 5  # refused up front, not after a long evaluation


@pytest.mark.parametrize("edit, needle", [
    (lambda f: f.update(parameter={"name": "link", "value": 1e300, "range": [0.6, 1e300]}), "parameter.value"),
    (lambda f: f["legs"][1].update(link="link**8*link**8*link**8"), "degree 24"),
    (lambda f: f["legs"][1].update(link="1/(link - 1)"), "pole"),
    (lambda f: f["legs"][1].update(link="sqrt(link)"), "rational function"),
    (lambda f: f["legs"][1].update(link="10**6 * link**4 * 10**6"), "magnitude"),
])
def test_family_expressions_bounded_up_front(tmp_path, edit, needle):
    data = yaml.safe_load(builtin_designs()["rpr2prr-family"].read_text())
    edit(data)
    t0 = time.process_time()
    with pytest.raises(DesignError, match=needle):
        load_design(_write(tmp_path, data))
    assert time.process_time() - t0 < 5


# --------------------------------------------------------------------------- exit codes, JSON, plain text
@pytest.mark.parametrize("args, needle", [
    (("dkp", "ipc-3rpr", "--rho", "-14.98,15.38,12"), "must be positive"),
    (("dkp", "ipc-3rpr", "--rho", "1e300,1e300,1e300"), "beyond"),
    (("cusps", "ipc-3rpr", "--rho1", "1e300"), "beyond"),
    (("cusps", "rpr2prr-family@1e300", "--rho1", "1"), "outside the family range"),
    (("cusps", "rpr2prr-family@nan", "--rho1", "1"), "finite"),
    (("transition", "ipc-3rpr", "--rho1", "17", "--cusp", "1", "--radius", "1e-300"), "--radius"),
    (("transition", "ipc-3rpr", "--rho1", "17", "--cusp", "1", "--radius", "1e300"), "--radius"),
    (("range", "ipc-3rpr", "--out", ""), "empty name"),
])
def test_refusals_exit_3(tmp_path, args, needle):
    res = _run(*args, cwd=tmp_path)
    assert res.exit_code == 3, res.output
    assert needle in res.output
    assert not any(tmp_path.iterdir())  # nothing written for a refused run


def test_duplicate_key_and_boolean_coordinate_exit_3(tmp_path):
    text = builtin_designs()["ipc-3rpr"].read_text() + "name: again\n"
    res = _run("design", "show", _write(tmp_path, text))
    assert res.exit_code == 3 and "duplicate key" in res.output
    data = _ipc()
    data["platform"][1][0] = True
    res = _run("design", "show", _write(tmp_path, data, "b.yaml"))
    assert res.exit_code == 3 and "platform.1.0" in res.output


@pytest.mark.parametrize("name", ["[/x]", "[bold red]boom", "a$b$c", "x]]][[[/]"])
def test_names_with_markup_are_printed_as_they_are(tmp_path, name):
    data = _ipc()
    data["name"] = name
    path = _write(tmp_path, data)
    res = _run("design", "show", path)
    assert res.exit_code == 0 and name in res.output
    res = _run("dkp", path, "--rho", "14.98,15.38,12")
    assert res.exit_code == 0 and f"{name}: 6 real assembly modes" in res.output
    res = _run("dkp", path, "--rho", "1,1,1")  # an error message holding the name
    assert res.exit_code == 3 and name in res.output


def test_every_json_output_is_strict():
    for args in (("designs",), ("design", "show", "rpr2prr-family"), ("dkp", "ipc-3rpr", "--rho", "14.98,15.38,12"),
                 ("cusps", "ipc-3rpr", "--rho1", "17"), ("conditions", "ipc-3rpr")):
        res = _run(*args, "--json")
        assert res.exit_code == 0, res.output
        _strict(res.stdout)


# --------------------------------------------------------------------------- output places
def test_range_keeps_foreign_files_and_replaces_only_its_own(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "range.json").write_text("mine")
    args = ("range", "ipc-3rpr", "--rho1-min", "16", "--rho1-max", "18", "--samples", "2", "--out", out)
    res = _run(*args)
    assert res.exit_code == 3 and "not empty" in res.output
    res = _run(*args, "--overwrite")
    assert res.exit_code == 3 and "not written by a cuspidal run" in res.output
    assert (out / "range.json").read_text() == "mine"
    (out / "range.json").unlink()
    (out / "notes.txt").write_text("mine")
    assert _run(*args, "--overwrite").exit_code == 0
    first = _strict((out / "range.json").read_text())
    assert first["complete"] is True
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["complete"] and set(manifest["files"]) == {"range.json", "cusp_curves.csv", "cusp_curves.png",
                                                                CLAIMS}
    assert _run(*args, "--overwrite").exit_code == 0  # its own files are replaced, the notes kept
    assert (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == [CLAIMS, MANIFEST, "cusp_curves.csv", "cusp_curves.png",
                                                     "notes.txt", "range.json"]


def test_replacing_an_interrupted_run_keeps_files_added_after_it(tmp_path):
    """A run that stopped early (its manifest incomplete, a temporary left as by a killed
    process) is replaced from its record of claimed files: a file the user put there afterwards
    is kept, the temporary and the claimed files go."""
    out = tmp_path / "out"
    args = ("range", "ipc-3rpr", "--rho1-min", "16", "--rho1-max", "18", "--samples", "2", "--out", out)
    assert _run(*args).exit_code == 0
    m = json.loads((out / MANIFEST).read_text())
    (out / MANIFEST).write_text(json.dumps({**m, "complete": False, "files": []}))  # as if killed
    (out / ".cusp_curves.png.partial").write_text("half")
    (out / "later.txt").write_text("mine")
    assert _run(*args).exit_code == 3  # not empty
    assert _run(*args, "--overwrite").exit_code == 0
    assert (out / "later.txt").read_text() == "mine"
    assert not (out / ".cusp_curves.png.partial").exists()
    assert json.loads((out / MANIFEST).read_text())["complete"] is True


@pytest.mark.parametrize("setup, out, needle", [
    (lambda t: (t / "afile").write_text("x"), "afile", "not a directory"),
    (lambda t: (t / "afile").write_text("x"), "afile/sub", "cannot be created"),
    (lambda t: None, "/proc/cuspidal-out", "cannot be created"),
    (lambda t: None, "y" * 300, "too long"),
])
def test_unusable_out_places_are_reported(tmp_path, setup, out, needle):
    setup(tmp_path)
    res = _run("range", "ipc-3rpr", "--rho1-min", "16", "--rho1-max", "18", "--samples", "2", "--out", out, cwd=tmp_path)
    assert res.exit_code == 3 and needle in res.output


def test_full_disk_while_writing_is_reported_and_the_run_marked_incomplete(tmp_path, monkeypatch):
    import errno

    import cuspidal.outputs as outputs

    real = outputs.Path.write_text

    def full(self, *a, **k):  # the data files fill the disk (their temporaries end in .partial)
        if self.name.endswith(".partial"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, *a, **k)

    monkeypatch.setattr(outputs.Path, "write_text", full)
    out = tmp_path / "out"
    res = _run("range", "ipc-3rpr", "--rho1-min", "16", "--rho1-max", "18", "--samples", "2", "--out", out)
    monkeypatch.undo()
    assert res.exit_code == 3 and "no space left" in res.output
    assert json.loads((out / MANIFEST).read_text())["complete"] is False
    assert not [p for p in out.iterdir() if p.name not in (MANIFEST, CLAIMS)]  # no half file left


@pytest.mark.parametrize("name", ["../../x", "/x", "..", "a/../../b", "\u202e", "", "x" * 300, "C:\\evil"])
def test_design_names_never_leave_the_default_directory(name):
    d = default_out(name, "figures")
    assert d.parts[:2] == ("runs", "cuspidal") and len(d.parts) == 4
    assert ".." not in d.parts and not d.is_absolute()
    assert safe_component(name) not in ("", ".", "..")


def test_plot_of_a_design_named_dotdot_writes_inside_runs(tmp_path):
    data = _ipc()
    data["name"] = "../../x"
    path = _write(tmp_path, data)
    work = tmp_path / "w"
    work.mkdir()
    res = _run("plot", path, "--rho1", "17", "--what", "curves", "--samples", "2", "--json", cwd=work)
    assert res.exit_code == 0, res.output
    f = Path(_strict(res.stdout)["files"]["curves"])
    assert f.parts[:2] == ("runs", "cuspidal") and (work / f).is_file()
    written = {p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file()}
    assert all(str(p).startswith("w/runs/cuspidal/") or p.name == "d.yaml" for p in written), written


def test_run_dir_names_are_plain(tmp_path):
    with RunDir(tmp_path / "o", tmp_path / "unused") as run:
        for bad in ("../x", "/x", "..", "a\x00b", ""):
            with pytest.raises(FileError):
                run.file(bad)
        run.write_json("a.json", {"x": float("nan"), "y": [float("inf"), 1.0]})
    assert _strict((tmp_path / "o" / "a.json").read_text()) == {"x": None, "y": [None, 1.0]}


# --------------------------------------------------------------------------- transitions that fail
def test_a_transition_that_does_not_change_mode_is_a_failure(tmp_path, monkeypatch):
    """A loop that comes back to its start mode is written (for inspection) and exits 1."""
    import cuspidal.transition as tr

    real = tr.plan_transition

    def returning(*a, **k):
        t = real(*a, **k)
        from dataclasses import replace

        return replace(t, assembly_mode_changed=False)

    monkeypatch.setattr(tr, "plan_transition", returning)
    res = _run("transition", "ipc-3rpr", "--rho1", "17", "--cusp", "1", "--out", tmp_path / "t")
    assert res.exit_code == 1 and "returned to its start mode" in res.output
    assert _strict((tmp_path / "t" / "transition.json").read_text())["assembly_mode_changed"] is False


# --------------------------------------------------------------------------- interrupts
def _children(pid: int) -> list:
    """The child processes of ``pid`` (Linux's ``/proc``), or ``None`` where it does not say."""
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return f.read().split()
    except OSError:
        return None


def _interrupt(args, cwd, settle: float, limit: float = 60.0):
    """Run a command, Ctrl-C it ``settle`` seconds after it has started worker processes (or
    after ``limit`` seconds where the system does not list a process's children), and return
    its exit code and output."""
    env = {**os.environ, "PYTHONPATH": SRC}
    p = subprocess.Popen([sys.executable, "-m", "cuspidal.cli", *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    start = time.monotonic()
    while time.monotonic() - start < limit and p.poll() is None:
        kids = _children(p.pid)
        if kids is None:
            time.sleep(limit)
            break
        if kids:
            time.sleep(settle)  # the workers are counting sections
            break
        time.sleep(0.05)
    assert p.poll() is None, "the command ended before it could be interrupted"
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=120)
    return p.returncode, out + err


@pytest.mark.slow
def test_sigint_during_a_range_sweep_exits_130_and_saves_what_was_counted(tmp_path):
    """Ctrl-C while the sweep's worker processes count sections: exit 130, no traceback, the
    partial result and the manifest say they are incomplete."""
    rc, text = _interrupt(["range", "rpr2prr-d1", "--out", "sig", "--jobs", "2"], tmp_path, 1.5)
    assert rc == 130, text
    assert "interrupted" in text and "Traceback" not in text
    saved = _strict((tmp_path / "sig" / "range.json").read_text())
    assert saved["complete"] is False and isinstance(saved["sections_counted"], list)
    assert json.loads((tmp_path / "sig" / MANIFEST).read_text())["complete"] is False


def test_an_interrupted_range_saves_the_sections_counted(tmp_path, monkeypatch):
    """Ctrl-C after two sections (raised where the third would be counted): exit 130, range.json
    holds the two sections and says it is incomplete, the manifest too."""
    import cuspidal.joint_space as js

    real, calls = js._section_cusps, []

    def interrupted(*a, **k):
        calls.append(a[1])
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(js, "_section_cusps", interrupted)
    out = tmp_path / "sig"
    res = _run("range", "ipc-3rpr", "--rho1-min", "16", "--rho1-max", "18", "--samples", "5", "--out", out)
    assert res.exit_code == 130 and "interrupted" in res.output and "range.json" in res.output
    saved = _strict((out / "range.json").read_text())
    assert saved["complete"] is False and [s["rho1"] for s in saved["sections_counted"]] == calls[:2]
    assert json.loads((out / MANIFEST).read_text())["complete"] is False
