import os

import numpy as np
import pytest

from omniform.scenarios import load_scenario

# the suite compiles on a cold cache (a fresh clone): no compile note amid the commands' output
# (tests/test_compiled_cache.py checks the notes in processes of its own)
os.environ.setdefault("OMNIFORM_QUIET_COMPILE", "1")
# cuspidal's disk cache of derived conditions goes to a directory of this run, not the user's
# ~/.cache (tests/test_cuspidal_cache.py points it elsewhere itself)
if "CUSPIDAL_CACHE_DIR" not in os.environ:
    import atexit
    import shutil
    import tempfile

    os.environ["CUSPIDAL_CACHE_DIR"] = _CUSPIDAL_CACHE = tempfile.mkdtemp(prefix="cuspidal-cache-")
    atexit.register(shutil.rmtree, _CUSPIDAL_CACHE, True)


@pytest.fixture
def paper():
    return load_scenario("paper-sim")


@pytest.fixture
def rng():
    return np.random.default_rng(20091208)


def pytest_collection_modifyitems(config, items):
    """Files with the most slow tests first (``make test`` keeps this order among its workers,
    each file whole on one worker), so that the files left to start last are short ones (its
    effect on the wall time has not been measured apart from other changes). Tests keep their
    order in a file."""
    weight = {}
    for item in items:
        weight[item.path] = weight.get(item.path, 0) + (10 if item.get_closest_marker("slow") else 1)
    items.sort(key=lambda item: -weight[item.path])
