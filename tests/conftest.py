from pathlib import Path

import pytest
import torch

# One intra-op thread: two threads collapse when anything else uses a core (docs/design.md, Threads).
torch.set_num_threads(1)

# Made by running the official NWM code with random weights (docs/design.md, Reference vectors): the
# parity tests reproduce them to 1e-5. Committed, so a fresh clone runs them.
VECTORS = Path(__file__).resolve().parent / "fixtures" / "reference_vectors"


@pytest.fixture(scope="session")
def vectors_dir():
    assert VECTORS.is_dir(), f"reference vectors missing at {VECTORS}"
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
