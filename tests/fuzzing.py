"""What the fuzz suites share: derandomised hypothesis settings whose example count an
environment variable raises, a tally of how each generated case ended, written as JSON at the end
of a module when another variable names a file, the leaf paths of a nested mapping, setting one
of them, and the strategy of hostile values put there."""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st


class FuzzSuite:
    """One module's fuzzing: ``{prefix}_EXAMPLES=N`` runs ``N`` examples per test (default each
    test's own), ``{prefix}_REPORT=FILE`` writes the tally there."""

    def __init__(self, prefix: str):
        self.examples = int(os.environ.get(f"{prefix}_EXAMPLES", "0"))
        self.report_env = f"{prefix}_REPORT"
        self.counts: dict[str, Counter] = {}

    def settings(self, default: int):
        return settings(max_examples=self.examples or default, deadline=None, derandomize=True,
                        database=None,
                        suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                               HealthCheck.function_scoped_fixture])

    def tally(self, test: str, outcome: str) -> None:
        self.counts.setdefault(test, Counter())[outcome] += 1

    def report_fixture(self):
        """A module-scoped autouse fixture writing the tally when the module ends."""

        @pytest.fixture(scope="module", autouse=True)
        def _report():
            yield
            path = os.environ.get(self.report_env)
            if path:
                Path(path).write_text(json.dumps({k: dict(v) for k, v in self.counts.items()}, indent=2))

        return _report


def leaves(node, prefix=()):
    """Every path of a nested mapping/list: the leaves, and each non-empty list itself."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from leaves(v, prefix + (k,))
    elif isinstance(node, list) and node:
        yield prefix
        for i, v in enumerate(node):
            yield from leaves(v, prefix + (str(i),))
    else:
        yield prefix


def set_at(data, path, value) -> None:
    """Put ``value`` at ``path`` (a tuple of keys, list indices as strings) of a nested mapping."""
    node = data
    for k in path[:-1]:
        node = node[int(k)] if isinstance(node, list) else node[k]
    if isinstance(node, list):
        node[int(path[-1])] = value
    else:
        node[path[-1]] = value


def hostile_values(nasty, small: float, inner: int):
    """Values for a field of a file: huge and small integers, any float (NaN, infinities), floats
    within ``±small``, booleans, ``None``, the strings ``nasty``, any short text, and lists (of
    lists of at most ``inner``) and small mappings of those."""
    scalars = st.one_of(
        st.integers(min_value=-(10**30), max_value=10**30),
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(min_value=-small, max_value=small),
        st.booleans(),
        st.none(),
        st.sampled_from(nasty),
        st.text(max_size=20),
    )
    return st.one_of(scalars, st.lists(scalars, max_size=4), st.lists(st.lists(scalars, max_size=inner), max_size=3),
                     st.dictionaries(st.text(max_size=5), scalars, max_size=2))
