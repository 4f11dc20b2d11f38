from pathlib import Path

import pytest

from control.nnpc.dataset import generate_dataset


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """Four simulated dyads (the minimum), eight trials each."""
    out = tmp_path_factory.mktemp("nnpc_data")
    generate_dataset(out, 1, seed=5, workers=2)
    return out
