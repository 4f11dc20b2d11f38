from pathlib import Path

import pytest

from control.nnpc.dataset import generate_dataset

TINY_TRIALS = [("translation", "left", False), ("rotation", "cw", False), ("translation", "right", True)]


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """Four simulated dyads (the minimum), three trials each: both tasks, blind and sighted."""
    out = tmp_path_factory.mktemp("nnpc_data")
    generate_dataset(out, 1, seed=5, workers=2, trials=TINY_TRIALS)
    return out
