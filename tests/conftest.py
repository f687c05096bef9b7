import os

import numpy as np
import pytest

from omniform.scenarios import load_scenario

# the suite compiles on a cold cache (a fresh clone): no compile note amid the commands' output
# (tests/test_compiled_cache.py checks the notes in processes of its own)
os.environ.setdefault("OMNIFORM_QUIET_COMPILE", "1")


@pytest.fixture
def paper():
    return load_scenario("paper-sim")


@pytest.fixture
def rng():
    return np.random.default_rng(20091208)
