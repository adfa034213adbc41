"""CDiT against the official code: reference vectors, key layout, shapes, context handling."""
import re

import pytest
import torch

from nwm.models.cdit import CDIT_SIZES, CDiT, CDiT_models, size_of


def _rel(a, b):
    return ((a - b).norm() / b.norm()).item()


def test_tiny_forward_reproduces_reference_vector(vectors_dir):
    ref = torch.load(vectors_dir / "cdit_tiny_forward.pt", weights_only=True)
    model = CDiT(**ref["config"]).eval()
    model.load_state_dict(ref["state_dict"], strict=True)
    i = ref["inputs"]
    with torch.no_grad():
        out = model(i["x"], i["t"], i["y"], i["x_cond"], i["rel_t"])
    assert out.shape == ref["output"].shape
    assert _rel(out, ref["output"]) <= 1e-5


def _reference_keys(path):
    keys = {}
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        name, shape = line.split("\t")
        keys[name] = tuple(int(s) for s in re.findall(r"\d+", shape))
    return keys


@pytest.mark.parametrize("name,file", [("CDiT-S/2", "cdit-s_2"), ("CDiT-B/2", "cdit-b_2"),
                                       ("CDiT-L/2", "cdit-l_2"), ("CDiT-XL/2", "cdit-xl_2")])
def test_official_configs_have_the_official_keys_and_shapes(vectors_dir, name, file):
    with torch.device("meta"):
        model = CDiT_models[name](context_size=4, input_size=28, in_channels=4)
    ours = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    path = vectors_dir / f"{file}_state_dict_keys.txt"
    assert ours == _reference_keys(path)
    header = path.read_text().splitlines()[0]  # "# CDiT-S/2, ...; 49227680 parameters"
    assert sum(v.numel() for v in model.parameters()) == int(re.search(r"(\d+) parameters", header).group(1))
    # the official key list alone tells its size (how `--official` checks a file against --official-model)
    official = {k: torch.empty(shape, device="meta") for k, shape in _reference_keys(path).items()}
    layout = {k: v for k, v in CDIT_SIZES[name].items() if k != "num_heads"}   # heads leave no shape of their own
    assert size_of(official) == {"name": name, **layout, "in_channels": 4, "context_size": 4, "input_size": 28}
    assert size_of({"blocks.0.x": torch.zeros(1)}) is None                        # not a CDiT's weights


def test_context_is_embedded_once_and_forward_matches_split_path():
    torch.manual_seed(0)
    model = CDiT_models["CDiT-Ti/2"](context_size=3, input_size=8).eval()
    for p in model.parameters():  # leave adaLN-Zero: make every path active
        torch.nn.init.normal_(p, std=0.05)
    x, x_cond = torch.randn(2, 4, 8, 8), torch.randn(2, 3, 4, 8, 8)
    t, y, rel_t = torch.tensor([3, 900]), torch.randn(2, 3), torch.tensor([1 / 128, 4 / 128])
    with torch.no_grad():
        full = model(x, t, y, x_cond, rel_t)
        split = model.forward_with_context(x, t, y, model.embed_context(x_cond), rel_t)
        other_action = model(x, t, y.flip(0), x_cond, rel_t)
        no_action = model(x, t, None, x_cond, rel_t)
    assert full.shape == (2, 8, 8, 8)
    torch.testing.assert_close(full, split)
    assert (full - other_action).abs().max() > 1e-3  # the action changes the output
    assert (full - no_action).abs().max() > 1e-3     # unlabeled mode drops the action term


def test_cross_attention_matches_torch_multihead_attention():
    from nwm.models.cdit import CrossAttention
    torch.manual_seed(0)
    ours = CrossAttention(48, 4)
    ref = torch.nn.MultiheadAttention(48, 4, bias=True, add_bias_kv=True, batch_first=True)
    ref.load_state_dict(ours.state_dict())
    q, ctx = torch.randn(2, 5, 48), torch.randn(2, 7, 48)
    torch.testing.assert_close(ours(q, ctx), ref(q, ctx, ctx, need_weights=False)[0], atol=1e-6, rtol=1e-5)


def test_any_context_length_and_latent_size():
    model = CDiT_models["CDiT-Ti/2"](context_size=1, input_size=12)
    out = model(torch.randn(1, 4, 12, 12), torch.tensor([5]), torch.zeros(1, 3), torch.randn(1, 1, 4, 12, 12),
                torch.zeros(1))
    assert out.shape == (1, 8, 12, 12)


def test_context_noise_embedding_starts_as_the_model_without_it_and_then_tells_noise_levels_apart():
    torch.manual_seed(0)
    plain = CDiT_models["CDiT-Ti/2"](context_size=3, input_size=8).eval()
    for p in plain.parameters():
        torch.nn.init.normal_(p, std=0.05)
    leveled = CDiT_models["CDiT-Ti/2"](context_size=3, input_size=8, context_noise_embedding=True).eval()
    missing = leveled.load_state_dict(plain.state_dict(), strict=False).missing_keys
    assert missing and all(k.startswith("context_noise_embedder.") for k in missing)
    x, x_cond = torch.randn(2, 4, 8, 8), torch.randn(2, 3, 4, 8, 8)
    t, y, rel_t = torch.tensor([3, 900]), torch.randn(2, 3), torch.tensor([1 / 128, 4 / 128])
    levels = torch.tensor([[0.0, 0.0, 0.3], [0.1, 0.2, 0.5]])
    with torch.no_grad():
        reference = plain(x, t, y, x_cond, rel_t)
        torch.testing.assert_close(leveled(x, t, y, x_cond, rel_t, levels), reference)  # zero-init output
        torch.nn.init.normal_(leveled.context_noise_embedder.mlp[2].weight, std=0.05)
        clean = leveled(x, t, y, x_cond, rel_t)
        torch.testing.assert_close(leveled(x, t, y, x_cond, rel_t, torch.zeros(2, 3)), clean)  # None = all clean
        noised = leveled(x, t, y, x_cond, rel_t, levels)
        assert (noised - clean).abs().max() > 1e-3  # the level reaches the output
        torch.testing.assert_close(plain(x, t, y, x_cond, rel_t, torch.zeros(2, 3)), reference)
        with pytest.raises(ValueError, match="without context_noise_embedding"):
            plain(x, t, y, x_cond, rel_t, levels)  # an official-layout model cannot be told its context is noised
