import numpy as np
import pytest

from omniform.scenarios import load_scenario


@pytest.fixture
def paper():
    return load_scenario("paper-sim")


@pytest.fixture
def rng():
    return np.random.default_rng(20091208)
