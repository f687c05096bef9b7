"""Fuzzing the surfaces that came after the scenarios: sweep grids, task files, topic maps,
rosbag2 metadata, output names, the Python API's arguments and the on-robot node.

For every input the outcome must be the package's own refusal (a ``ValueError`` subclass:
``ArgumentError``, ``ScenarioError``, ``LogError``, ``FileError``; ``ArgumentTypeError`` is
also a ``TypeError``) or a result that keeps the surface's promise (points that are distinct
scenarios, a template that formats with the follower number only, a path inside the
directory, a task that is reused only if it is the very task written, a diverged estimate
flagged). Any other exception fails. Examples are derandomised and bounded, as in
``tests/test_fuzz_scenarios.py``; ``OMNIFORM_FUZZ_EXAMPLES=N`` runs N per test.
"""

from __future__ import annotations

import json
import math
import string
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from fuzzing import FuzzSuite
from omniform import arguments as args
from omniform.campaigns.sweep import (_load_task, _task_file, parse_grid, sweep_points)
from omniform.files import FileError, OutputDir, check_name, write_text
from omniform.io.recording import LogError
from omniform.io.ros2 import TopicMap, _bag_file, bag_info

SUITE = FuzzSuite("OMNIFORM_FUZZ")
_settings = SUITE.settings


NASTY = ["0.1", "0.10", "1e-1", "1", "1.0", "-1", "0", "[", "]", "[0.1,0.2]", "{a: 1}", "!!python/name:os.system",
         "!!binary aGk=", "!!set {a}", "&a 1", "*a", "'x'", '"y"', "true", "null", ".nan", ".inf", "1e400",
         "9**9**9", "[/x]", "\x00", "ekf", "ukf", "nosuch", "", " ", "2*pi", "sqrt(2)", "0x10"]
FIELDS = ["followers.d.0", "followers.d.1", "estimator.initial_range_scale", "estimator.kind", "dt",
          "duration", "trials", "seed", "name", "nosuch", "followers.d", "a..b", "", "followers.d.0.x"]


# ------------------------------------------------------------------ --grid
@_settings(120)
@given(st.lists(st.tuples(st.sampled_from(FIELDS),
                          st.lists(st.one_of(st.sampled_from(NASTY), st.text(max_size=6)), min_size=0, max_size=4)),
                min_size=1, max_size=2))
def test_grid_specs_are_refused_or_give_distinct_points(items):
    specs = [f"{k}={','.join(vs)}" for k, vs in items]
    try:
        axes = parse_grid(specs)
        points = sweep_points("paper-sim", ["duration=0.3"], axes, max_points=64)
    except ValueError as exc:  # ScenarioError, or a refusal of the grid
        assert str(exc)
        return
    dicts = [json.dumps(sc.to_dict(), sort_keys=True) for _, sc in points]
    assert len(set(dicts)) == len(dicts)  # never one scenario twice
    for values, sc in points:
        json.dumps(list(values), allow_nan=False)  # canonical values are plain, finite data
        for (key, _), v in zip(axes, values):
            node = sc.to_dict()
            for part in key.split("."):
                node = node[int(part)] if isinstance(node, list) else node[part]
            assert node == v


# ------------------------------------------------------------------ task files
def _task(K=5, B=3, first=4):
    idx = np.arange(first, first + B, dtype=np.int64)
    data = {"col_trial": idx, "col_finite": np.ones(B, np.int64), "col_rho_rms_0": np.linspace(0.1, 0.3, B),
            "nees_sum": np.linspace(1, 2, K), "wall_time_s": np.array(0.5), "kernel": np.array("soa"),
            "campaign_cpu_s": np.array(0.4), "task_s": np.array(0.6), "task_cpu_s": np.array(0.5)}
    return data, idx


MUTATIONS = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 10_000), st.integers(1, 255)),
    st.tuples(st.just("truncate"), st.integers(0, 10_000), st.just(0)),
    st.tuples(st.just("drop"), st.sampled_from(["col_trial", "nees_sum", "checksum", "sweep", "point",
                                                "block_index", "kernel"]), st.just(0)),
    st.tuples(st.just("value"), st.sampled_from(["col_rho_rms_0", "nees_sum", "col_trial", "wall_time_s"]),
              st.sampled_from([math.nan, math.inf, -1.0, 0.0, 1e300, 7.0])),
    st.tuples(st.just("identity"), st.sampled_from(["sweep", "point", "point_index", "block_index",
                                                    "trial_first", "trial_count"]), st.integers(0, 3)),
    st.tuples(st.just("none"), st.just(0), st.just(0)),
)


@_settings(150)
@given(MUTATIONS)
def test_a_task_file_is_reused_only_if_it_is_the_task_written(mutation):
    data, idx = _task()
    kind, where, what = mutation
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p0001-b00002.npz"
        full = _task_file(data, "sweepdigest", "pointdigest", 1, 2, idx)
        if kind == "value":
            a = np.array(full[where], dtype=float if where != "col_trial" else np.int64, copy=True)
            if a.ndim:
                a.flat[0] = what if where != "col_trial" else int(min(abs(what), 99)) if math.isfinite(what) else 0
            else:
                a = np.array(what)
            full = {**full, where: a}
        elif kind == "drop":
            full = {k: v for k, v in full.items() if k != where}
        elif kind == "identity":
            v = full[where]
            full = {**full, where: np.asarray(str(v) + "x") if v.dtype.kind == "U" else np.asarray(int(v) + 1 + what)}
        np.savez(path, **full)
        raw = path.read_bytes()
        if kind == "flip" and raw:
            b = bytearray(raw)
            b[where % len(b)] ^= what
            path.write_bytes(bytes(b))
        elif kind == "truncate":
            path.write_bytes(raw[: where % max(1, len(raw))])
        unchanged = path.read_bytes() == raw and kind == "none"
        got, why = _load_task(path, "sweepdigest", "pointdigest", 1, 2, idx, 5, config_matched=True)
    if got is None:
        assert why and isinstance(why, str)
        assert not unchanged
        return
    # reused: exactly the results written (a changed byte that still loads must match the checksum)
    assert set(got) == set(data)
    for k in data:
        np.testing.assert_array_equal(got[k], data[k])


# ------------------------------------------------------------------ topic maps
TOPIC_TEXT = st.one_of(st.sampled_from(["/f{i}/va", "{i}", "/f{0}", "/f{}", "{i.__class__}", "{i:9999}", "/a b",
                                        "/x\x00", "{{i}}", "/" + "x" * 300, "", "[/x]", "/f_{i}/cmd_vel"]),
                       st.text(alphabet=string.printable, max_size=12))
KEYS = st.sampled_from(["view_angles", "leader_cmd_vel", "follower_cmd_vel", "estimate", "truth", "followers",
                        "nosuch", "[/x]"])
VALUES = st.one_of(TOPIC_TEXT, st.integers(-5, 10**13), st.booleans(), st.none(), st.floats(allow_nan=True),
                   st.lists(st.text(max_size=3), max_size=2))


def _template_is_safe(tm: TopicMap) -> None:
    for name in ("view_angles", "leader_cmd_vel", "follower_cmd_vel", "estimate", "truth"):
        t = getattr(tm, name)
        out = t.format(i=7)  # formats with the follower number only, never more
        assert out == t.replace("{i}", "7")
        assert 0 < len(t) <= 256 and not any(c.isspace() for c in t)
    assert tm.followers is None or (isinstance(tm.followers, int) and 1 <= tm.followers <= 1000)


@_settings(150)
@given(st.dictionaries(KEYS, VALUES, max_size=4), st.booleans())
def test_topic_maps_are_refused_or_format_safely(data, inline):
    if inline:
        text = ",".join(f"{k}={v}" for k, v in data.items())
        try:
            tm = TopicMap.parse(text)
        except LogError as exc:
            assert str(exc)
            return
    else:
        with tempfile.TemporaryDirectory() as tmp:
            p = Path(tmp) / "topics.yaml"
            p.write_text(yaml.safe_dump(data))
            try:
                tm = TopicMap.parse(str(p))
            except LogError as exc:
                assert str(exc)
                return
    _template_is_safe(tm)


@_settings(60)
@given(st.binary(max_size=200))
def test_topic_files_of_any_bytes(raw):
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "topics.yaml"
        p.write_bytes(raw)
        try:
            tm = TopicMap.parse(str(p))
        except LogError:
            return
    _template_is_safe(tm)


# ------------------------------------------------------------------ rosbag2 metadata
META_LEAVES = st.one_of(st.integers(-3, 10**30), st.text(max_size=12), st.booleans(), st.none(),
                        st.sampled_from(["bag_0.mcap", "../x.mcap", "/etc/passwd", "sqlite3", "mcap", "zstd", ""]))
META = st.recursive(META_LEAVES, lambda c: st.one_of(st.lists(c, max_size=3),
                                                     st.dictionaries(st.sampled_from(
                                                         ["rosbag2_bagfile_information", "relative_file_paths",
                                                          "storage_identifier", "compression_format", "message_count",
                                                          "topics_with_message_count", "topic_metadata", "name",
                                                          "files", "path"]), c, max_size=4)), max_leaves=12)


@_settings(120)
@given(st.one_of(META.map(lambda m: yaml.safe_dump(m).encode()), st.binary(max_size=120)), st.integers(0, 2))
def test_bag_metadata_is_refused_or_names_a_file_inside_the_bag(meta, n_mcaps):
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        bag.mkdir()
        (bag / "metadata.yaml").write_bytes(meta)
        for i in range(n_mcaps):
            (bag / f"bag_{i}.mcap").write_bytes(b"\x89MCAP0\r\n")
        try:
            info = bag_info(bag)
            f = _bag_file(bag)
        except LogError as exc:
            assert str(exc)
            return
        assert f.parent == bag and f.is_file() and f.name in info["files"]


# ------------------------------------------------------------------ names and ownership
NAMES = st.one_of(st.text(max_size=20), st.sampled_from(["../x", "/x", "a/../../b", ".", "..", "a/./b", "x" * 300,
                                                         ".omniform-manifest.json", ".omniform-tmp-1-x", "~/x",
                                                         "a\x00b", "ok.txt", "sub/ok.txt"]))


@_settings(120)
@given(NAMES)
def test_output_names_stay_inside_and_never_replace_a_foreign_file(name):
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "out"
        root.mkdir()
        (root / "mine.txt").write_text("mine")
        (root / "sub").mkdir()
        (root / "sub" / "theirs.txt").write_text("theirs")
        with OutputDir(root, extend=True) as place:
            try:
                p = place.file(name)
            except FileError as exc:
                assert str(exc)
            else:
                resolved = p.resolve()
                assert root.resolve() in resolved.parents
                write_text(p, "omniform")
            for foreign in ("mine.txt", "sub/theirs.txt"):
                with pytest.raises(FileError):
                    write_text(root / foreign, "overwritten")
        assert (root / "mine.txt").read_text() == "mine"
        assert (root / "sub" / "theirs.txt").read_text() == "theirs"
        try:
            check_name(name)
        except FileError:
            pass


# ------------------------------------------------------------------ the Python API's arguments
ANY = st.one_of(st.integers(-10**20, 10**20), st.floats(allow_nan=True), st.booleans(), st.none(), st.text(max_size=4),
                st.lists(st.integers(-3, 2**33), max_size=4), st.just(np.int64(3)), st.just(np.float64(2.0)),
                st.just(complex(1, 2)), st.just(2**64), st.just(np.uint64(5)))


@_settings(200)
@given(ANY, ANY, ANY)
def test_argument_checks_refuse_or_return_values_in_range(trials, seed, indices):
    for check in (lambda: args.count("trials", trials, 1, args.MAX_TRIAL + 1),
                  lambda: args.seed(seed), lambda: args.trial_indices(indices),
                  lambda: args.real("t", seed)):
        try:
            v = check()
        except args.ArgumentError as exc:
            assert isinstance(exc, ValueError) and str(exc)
            continue
        if isinstance(v, np.ndarray):
            assert v.dtype == np.int64 and v.size == np.unique(v).size and (v >= 0).all() and (v <= args.MAX_TRIAL).all()
        elif isinstance(v, float):
            assert math.isfinite(v)
        else:
            assert type(v) is int and v >= 0


@pytest.fixture(scope="module")
def node_scenario():
    from omniform.scenarios import load_scenario

    return load_scenario("paper-sim", ["duration=0.3"])


@_settings(80)
@given(st.lists(st.tuples(st.floats(-1e308, 1e308), st.floats(-1e308, 1e308)), min_size=1, max_size=4),
       st.one_of(st.none(), st.floats(allow_nan=True), st.booleans(), st.text(max_size=2)), st.booleans())
def test_the_node_flags_every_non_finite_estimate(node_scenario, inputs, t, compiled):
    from omniform import FormationNode

    node = FormationNode.from_scenario(node_scenario, compiled=compiled)
    y = [[2.18, 1.05], [-1.88, 0.52]]
    for k, u in enumerate(inputs):
        try:
            with np.errstate(all="ignore"):
                out = node.step(y, list(u), t=None if t is None else (t if k == 0 else None))
        except (ValueError, TypeError) as exc:
            assert isinstance(exc, args.ArgumentError) or "timestamp" in str(exc) or "u_leader" in str(exc)
            return
        bad = ~(np.isfinite(out.s).all(axis=1) & np.isfinite(out.P).all(axis=(1, 2)))
        assert not (bad & ~out.diverging).any()
