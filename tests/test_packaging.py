"""The package: an SPDX license and a LICENSE file, a core without the heavy parts, a wheel and
an sdist built without deprecation warnings, and an sdist whose tests pass once unpacked."""

import email
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_license_is_an_spdx_string_with_its_file():
    assert PYPROJECT["project"]["license"] == "BSD-3-Clause"
    assert "BSD 3-Clause License" in (ROOT / "LICENSE").read_text()


def test_core_leaves_the_heavy_parts_to_extras():
    core = " ".join(PYPROJECT["project"]["dependencies"]).lower()
    for heavy in ("opencv", "imageio", "ffmpeg", "scipy", "filterpy", "pytest", "mcap", "flint", "dask"):
        assert heavy not in core, heavy
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert any(d.startswith("opencv-python-headless") for d in extras["vision"])
    assert any(d.startswith("imageio-ffmpeg") for d in extras["video"])


def test_missing_extra_message_names_the_extra():
    from omniform.optional import MissingExtra, missing_extra, require

    with pytest.raises(MissingExtra, match=r"pip install 'omniform\[vision\]'"):
        try:
            raise ModuleNotFoundError("No module named 'cv2'", name="cv2")
        except ModuleNotFoundError as exc:
            raise MissingExtra(missing_extra(exc)) from None
    assert missing_extra(ModuleNotFoundError("x", name="imageio_ffmpeg")).endswith("pip install 'omniform[video]'")
    assert missing_extra(ModuleNotFoundError("x", name="numpy")) is None
    assert require("numpy") is np


def test_chi_square_quantile_without_scipy_matches_scipy():
    from scipy.stats import chi2

    from omniform.estimation.consistency import chi2_ppf

    for dof in (1, 2, 3, 6, 90, 6000, 600000):
        for p in (1e-6, 0.001, 0.025, 0.5, 0.975, 0.999, 1 - 1e-6):
            assert chi2_ppf(p, dof) == pytest.approx(chi2.ppf(p, dof), rel=1e-11), (p, dof)
    np.testing.assert_allclose(chi2_ppf([0.9, 0.5], [2, 3]), chi2.ppf([0.9, 0.5], [2, 3]), rtol=1e-12)
    assert chi2_ppf(0.0, 3) == 0.0 and chi2_ppf(1.0, 3) == np.inf and np.isnan(chi2_ppf(0.5, 0))


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """sdist and wheel built from a clean copy of the source tree, stderr kept."""
    tmp = tmp_path_factory.mktemp("pkg")
    src = tmp / "src-tree"
    skip = shutil.ignore_patterns(".venv", ".git", "runs", "__pycache__", "*.egg-info", "build", "dist",
                                  ".pytest_cache", ".hypothesis")
    shutil.copytree(ROOT, src, ignore=skip)
    dist = tmp / "dist"
    code = ("import warnings; warnings.simplefilter('always'); from setuptools import build_meta as b; "
            f"s = b.build_sdist({str(dist)!r}); w = b.build_wheel({str(dist)!r}); print('BUILT', s, w)")
    r = subprocess.run([sys.executable, "-c", code], cwd=src, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    built = next(ln for ln in r.stdout.splitlines() if ln.startswith("BUILT "))
    sdist, wheel = (dist / name for name in built.split()[1:])
    return sdist, wheel, r.stdout + r.stderr


def test_build_shows_no_deprecation_warning(built):
    *_, output = built
    # deprecations and Python warnings (SetuptoolsDeprecationWarning, BuildBackendWarning, ...);
    # distutils' "warning: byte-compiling is disabled" says only how this machine is set up
    lines = [ln for ln in output.splitlines() if "deprecat" in ln.lower() or re.search(r"[A-Za-z]Warning\b", ln)]
    assert lines == [], "\n".join(lines)


def test_wheel_metadata_and_data_files(built):
    _, wheel, _ = built
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
        msg = email.message_from_bytes(zf.read(meta))
    assert msg["License-Expression"] == "BSD-3-Clause"
    assert {"vision", "video", "all", "test"} <= set(msg.get_all("Provides-Extra"))
    core = [r for r in msg.get_all("Requires-Dist") if "extra ==" not in r]
    assert not any("opencv" in r or "scipy" in r or "imageio" in r for r in core), core
    assert {"omniform/msg/ViewAngles.msg", "omniform/msg/PolarState.msg", "omniform/scenarios/paper-sim.yaml"} <= names
    assert any(n.endswith("licenses/LICENSE") for n in names)


@pytest.mark.slow
def test_sdist_carries_its_tests_and_they_pass_unpacked(built, tmp_path):
    sdist, _, _ = built
    with tarfile.open(sdist) as tf:
        tf.extractall(tmp_path, filter="data")
        names = {n.split("/", 1)[1] for n in tf.getnames() if "/" in n}
    for needed in ("LICENSE", "tests/conftest.py", "tests/golden/paper_sim_short.json", "examples/landmark_bearing.py",
                   "examples/fault_injection.py", "src/omniform/msg/ViewAngles.msg", "Makefile"):
        assert needed in names, needed
    root = next(tmp_path.iterdir())
    env = {**os.environ, "PYTHONPATH": str(root / "src")}
    # the unpacked sources, not the installed package; tests that use conftest, golden files,
    # the examples and the message definitions
    tests = ["tests/test_simulation.py::test_golden_short_run", "tests/test_simulation.py::test_save_load_round_trip",
             "tests/test_observability_symbolic.py::test_landmark_example_published_answer",
             "tests/test_ros2_bag.py::test_replay_of_the_bag_is_exact", "tests/test_geometry.py"]
    probe = subprocess.run([sys.executable, "-c", "import omniform; print(omniform.__file__)"], cwd=root, env=env,
                           capture_output=True, text=True)
    assert probe.stdout.startswith(str(root / "src")), probe.stdout
    missing = [t for t in tests if not (root / t.split("::")[0]).is_file()]
    assert not missing, missing
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *tests], cwd=root, env=env,
                       capture_output=True, text=True, timeout=560)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert " passed" in r.stdout and "failed" not in r.stdout


def test_logs_without_the_logs_extra(tmp_path, monkeypatch):
    """A core install (no MCAP libraries): the default simulate runs and saves everything but
    its log, and says so; an explicit --log, and `omniform log` in MCAP, name the extra and exit
    1; CSV logs need nothing."""
    from typer.testing import CliRunner

    import omniform.optional as optional
    from omniform.cli import app

    real = optional.have
    monkeypatch.setattr(optional, "have", lambda m: False if m in ("mcap", "mcap_ros2") else real(m))
    assert "mcap" in PYPROJECT["project"]["optional-dependencies"]["logs"][0]
    assert not any("mcap" in d for d in PYPROJECT["project"]["dependencies"])
    runner = CliRunner()
    base = ["simulate", "-n", "1", "--set", "duration=1", "--no-figures"]
    r = runner.invoke(app, base + ["-o", str(tmp_path / "a")])
    assert r.exit_code == 0, r.output
    assert "no log written" in r.stderr and "pip install 'omniform[logs]'" in r.stderr
    assert (tmp_path / "a" / "timeseries.npz").is_file() and not (tmp_path / "a" / "log.mcap").exists()
    r = runner.invoke(app, base + ["-o", str(tmp_path / "b"), "--log", "--log-format", "ros2"])
    assert r.exit_code == 1 and "ROS 2 bags need the 'logs' extra" in r.stderr
    assert not (tmp_path / "b").exists()  # refused before anything was written
    r = runner.invoke(app, ["log", str(tmp_path / "a")])
    assert r.exit_code == 1 and "MCAP logs need the 'logs' extra" in r.stderr
    r = runner.invoke(app, ["log", str(tmp_path / "a"), "--format", "csv", "-q"])
    assert r.exit_code == 0 and (tmp_path / "a" / "log.csv").is_file()
