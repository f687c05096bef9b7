"""The on-disk cache of the section conditions' polynomials: written once, read by later
processes, the same numbers as a fresh derivation, invalidated when the deriving source changes,
a damaged entry derived again, and an entry only ever read as data."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from cuspidal import cache as disk, torus
from cuspidal.design import load_design


def _fresh(name):
    disk.clear_derived()
    return torus.section_conditions(load_design(name))


def _values(cond, rng):
    v = np.column_stack([rng.uniform(-np.pi, np.pi, (50, 2)), rng.uniform(0.5, 20, (50, 2))])
    return np.concatenate([cond.system(v, 17.0, 0.0).ravel(), cond.jacobian(v, 17.0, 0.0).ravel(),
                           cond.N_rows(v, 17.0, 0.0).ravel(),
                           cond.S_value(v[:, 0], v[:, 1], 17.0, v[:, 2], v[:, 3], 0.0),
                           cond.C_value(v[:, 0], v[:, 1], 17.0, v[:, 2], v[:, 3], 0.0)])


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CUSPIDAL_CACHE_DIR", str(tmp_path / "cache"))
    yield tmp_path / "cache"
    disk.clear_derived()


def test_cached_conditions_equal_a_fresh_derivation(cache, monkeypatch):
    d = load_design("ipc-3rpr")
    first = _fresh("ipc-3rpr")
    (entry,) = cache.glob("*.json")
    assert entry.stem == disk.cache_key(d)
    assert set(json.loads(entry.read_text())["functions"]) == {"system", "jac", "S", "C", "rows"}
    stamp = entry.stat().st_mtime_ns
    again = _fresh("ipc-3rpr")  # read from the cache
    assert entry.stat().st_mtime_ns == stamp
    monkeypatch.setenv("CUSPIDAL_CACHE_DIR", "off")
    plain = _fresh("ipc-3rpr")  # derived, no disk
    a, b, c = (_values(x, np.random.default_rng(5)) for x in (first, again, plain))
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a, c)
    assert str(again.S) == str(plain.S)  # the expressions, written on demand


def test_a_change_of_the_deriving_source_invalidates_the_entry(cache, monkeypatch):
    d = load_design("ipc-3rpr")
    _fresh("ipc-3rpr")
    old = disk.cache_key(d)
    monkeypatch.setattr(disk, "_SOURCE_DIGEST", ["another derivation"])
    new = disk.cache_key(d)
    assert new != old
    _fresh("ipc-3rpr")
    assert {p.stem for p in cache.glob("*.json")} == {old, new}
    # the digest really covers the deriving modules' text
    monkeypatch.setattr(disk, "_SOURCE_DIGEST", [])
    assert disk.source_digest() != "another derivation" and disk.cache_key(d) == old


def test_a_damaged_entry_is_derived_again(cache):
    d = load_design("ipc-3rpr")
    _fresh("ipc-3rpr")
    entry = cache / f"{disk.cache_key(d)}.json"
    good = json.loads(entry.read_text())
    short = {**good["functions"], "jac": good["functions"]["jac"][:3]}
    negative = json.loads(json.dumps(good))
    negative["functions"]["S"][0]["num"][0][0][0] = -1
    for bad in ("{not json", json.dumps({"key": "other", "functions": {}}),
                json.dumps({"key": entry.stem, "functions": {k: "def (" for k in disk.FUNCTIONS}}),
                json.dumps({"key": entry.stem, "functions": short}), json.dumps(negative)):
        entry.write_text(bad)
        cond = _fresh("ipc-3rpr")
        assert np.all(np.isfinite(_values(cond, np.random.default_rng(1))))
        assert json.loads(entry.read_text())["key"] == entry.stem  # rewritten


def test_a_second_process_skips_the_derivation(cache):
    code = ("import time; from cuspidal.design import load_design; from cuspidal import torus, derive; "
            "calls = []; f = derive.section_polynomials; "
            "derive.section_polynomials = lambda d: calls.append(1) or f(d); "
            "torus.section_conditions(load_design('ipc-3rpr')); print(len(calls))")
    env = {"CUSPIDAL_CACHE_DIR": str(cache), "PATH": "/usr/bin:/bin"}
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
            for _ in range(2)]
    assert [r.stdout.strip() for r in runs] == ["1", "0"], [r.stderr for r in runs]


def _zeroed(entry) -> str:
    """The entry's text with every coefficient set to zero: well-formed data of another derivation."""
    data = json.loads(entry.read_text())
    for polys in data["functions"].values():
        for poly in polys:
            for part in ("num", "den"):
                for term in poly[part] or ():
                    term[1] = (0.0).hex()
    return json.dumps(data)


def test_an_entry_is_data_and_code_put_in_it_never_runs(cache, tmp_path):
    """An entry holds the polynomials' terms, not code: Python source planted in an entry the user
    owns (the layout of an older cache, which held ``lambdify``'s source) runs nothing, and the
    conditions are derived again and the entry rewritten as data."""
    d = load_design("ipc-3rpr")
    _fresh("ipc-3rpr")
    entry = cache / f"{disk.cache_key(d)}.json"
    marker = tmp_path / "ran"
    code = f"def _lambdifygenerated(*a):\n    open({str(marker)!r}, 'w').write('x')\n    return 0\n"
    entry.write_text(json.dumps({"key": entry.stem, "functions": {k: code for k in disk.FUNCTIONS}}))
    entry.chmod(0o600)
    cond = _fresh("ipc-3rpr")
    assert np.all(np.isfinite(_values(cond, np.random.default_rng(2))))
    assert not marker.exists()
    terms = json.loads(entry.read_text())["functions"]["S"][0]["num"]
    assert terms and all(isinstance(e, list) and isinstance(c, str) for e, c in terms)


@pytest.mark.parametrize("where", ["directory", "entry", "symlink"])
def test_an_entry_others_could_have_written_is_not_read(cache, tmp_path, where):
    """A planted, well-formed entry under the design's key (every coefficient zero) is not used
    when the cache directory or the entry is writable by others, or the entry is a symbolic
    link: the conditions are derived again (and nothing is written into a directory others can
    write). The control: the same entry with the user's own modes is read."""
    d = load_design("ipc-3rpr")
    _fresh("ipc-3rpr")
    entry = cache / f"{disk.cache_key(d)}.json"
    planted = _zeroed(entry)
    if where == "symlink":
        target = tmp_path / "elsewhere.json"
        target.write_text(planted)
        entry.unlink()
        entry.symlink_to(target)
    else:
        entry.write_text(planted)
        (cache if where == "directory" else entry).chmod(0o777 if where == "directory" else 0o666)
    values = _values(_fresh("ipc-3rpr"), np.random.default_rng(2))
    assert np.all(np.isfinite(values)) and np.any(values != 0)
    if where == "directory":  # nothing written into a directory others can write
        assert entry.read_text() == planted
    if where == "entry":  # rewritten by the derivation; the control: with the user's own modes, it is read
        assert entry.read_text() != planted
        entry.write_text(planted)
        entry.chmod(0o644)
        np.testing.assert_array_equal(_values(_fresh("ipc-3rpr"), np.random.default_rng(2)), 0.0)
