import os
from pathlib import Path

import pytest
import torch

# One intra-op thread: two threads collapse when anything else uses a core (reference cpu-budget §6).
torch.set_num_threads(1)

REFERENCE = Path(os.environ.get("NWM_REFERENCE", Path(__file__).resolve().parents[2] / "shared" / "reference"))
VECTORS = REFERENCE / "vectors"


@pytest.fixture(scope="session")
def vectors_dir():
    if not VECTORS.is_dir():
        pytest.skip(f"reference vectors not found at {VECTORS} (set NWM_REFERENCE)")
    return VECTORS
