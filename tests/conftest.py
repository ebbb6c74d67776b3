"""Test-suite settings: one torch thread (small networks run fastest on one CPU thread, and tests run side by side)."""

import importlib.util

import matplotlib
import pytest
import torch as th

matplotlib.use("Agg")
th.set_num_threads(1)


def pytest_runtest_setup(item: pytest.Item) -> None:
    """Tests marked ``smax`` need JaxMARL, which the ``dev`` extra (what ``make test`` installs) includes: without it they
    fail with the install command instead of being skipped, so a broken install cannot pass as a green run."""
    if item.get_closest_marker("smax") is not None and importlib.util.find_spec("jaxmarl") is None:
        pytest.fail("JaxMARL is not installed: pip install -e '.[dev]' (or '.[smax]') to run the SMAX tests", pytrace=False)
