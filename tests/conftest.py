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


@pytest.fixture
def live_inception():
    """A factory of random Inception feature networks (the FID layout) whose features do not vanish:
    He-initialised convolutions (the default init shrinks the activations of its 94 layers to zero)."""
    def build():
        from nwm.metrics.fid import InceptionFeatures
        torch.manual_seed(0)
        net = InceptionFeatures(weights=None)
        for module in net.modules():
            if isinstance(module, torch.nn.Conv2d):
                torch.nn.init.kaiming_normal_(module.weight, nonlinearity="relu")
        return net
    return build
