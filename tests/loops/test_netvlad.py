"""EfficientNet-B0 in torchvision's layout, strict weight loading, NetVLAD pooling, clear errors."""

import numpy as np
import pytest
import torch

from autoloop.loops.config import DescriptorConfig
from autoloop.loops.descriptors import create_descriptor
from autoloop.loops.descriptors.efficientnet import EfficientNetB0
from autoloop.loops.features import FrameFeatures
from autoloop.loops.descriptors.netvlad import NetVLADLayer, load_backbone_weights

# facts from torchvision's efficientnet_b0 definition (EfficientNet_B0_Weights meta and module tree)
TORCHVISION_B0_NUM_PARAMS = 5_288_548
TORCHVISION_B0_KEYS = {
    "features.0.0.weight": (32, 3, 3, 3),
    "features.0.1.running_var": (32,),
    "features.1.0.block.0.0.weight": (32, 1, 3, 3),        # stage 1 has no expansion conv
    "features.1.0.block.1.fc1.weight": (8, 32, 1, 1),
    "features.1.0.block.2.0.weight": (16, 32, 1, 1),
    "features.2.0.block.0.0.weight": (96, 16, 1, 1),        # expansion x6
    "features.2.0.block.2.fc1.weight": (4, 96, 1, 1),       # squeeze = in_channels // 4
    "features.3.1.block.1.0.weight": (240, 1, 5, 5),
    "features.6.3.block.3.1.num_batches_tracked": (),
    "features.7.0.block.3.0.weight": (320, 1152, 1, 1),
    "features.8.0.weight": (1280, 320, 1, 1),
    "classifier.1.weight": (1000, 1280),
}


@pytest.fixture(scope="module")
def weights_file(tmp_path_factory):
    torch.manual_seed(0)
    model = EfficientNetB0()
    with torch.no_grad():  # non-trivial BN statistics so that eval mode matters
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
    path = tmp_path_factory.mktemp("w") / "efficientnet_b0.pth"
    torch.save(model.state_dict(), path)
    return path


def test_torchvision_layout():
    model = EfficientNetB0()
    assert sum(p.numel() for p in model.parameters()) == TORCHVISION_B0_NUM_PARAMS
    sd = model.state_dict()
    for key, shape in TORCHVISION_B0_KEYS.items():
        assert key in sd, key
        assert tuple(sd[key].shape) == shape, key
    x = torch.randn(1, 3, 64, 96)
    assert model.eval().forward_features(x).shape == (1, 1280, 2, 3)
    assert model(x).shape == (1, 1000)


def test_netvlad_backend_needs_weights():
    with pytest.raises(ValueError, match="needs the EfficientNet-B0 backbone weights: pass --weights FILE"):
        create_descriptor(DescriptorConfig(backend="netvlad"))


def test_bad_weight_files_are_named(tmp_path, weights_file):
    bad = tmp_path / "bad.pth"
    sd = torch.load(weights_file, weights_only=True)
    sd.pop("features.8.0.weight")
    sd["extra.weight"] = torch.zeros(1)
    torch.save(sd, bad)
    with pytest.raises(ValueError, match=r"bad\.pth: not a torchvision EfficientNet-B0 state dict.*features\.8\.0\.weight"):
        create_descriptor(DescriptorConfig(backend="netvlad", weights=bad))
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(ValueError, match="junk.pth: cannot read"):
        create_descriptor(DescriptorConfig(backend="netvlad", weights=junk))
    with pytest.raises(FileNotFoundError, match="missing.pth"):
        create_descriptor(DescriptorConfig(backend="netvlad", weights=tmp_path / "missing.pth"))


def test_weights_load_strictly_and_features_only(tmp_path, weights_file):
    desc = create_descriptor(DescriptorConfig(backend="netvlad", weights=weights_file, netvlad_input_size=(64, 48)))
    ref = torch.load(weights_file, weights_only=True)
    for key, value in desc.backbone.state_dict().items():
        torch.testing.assert_close(value, ref[key])
    only_features = tmp_path / "features_only.pth"
    torch.save({k: v for k, v in ref.items() if k.startswith("features.")}, only_features)
    desc2 = create_descriptor(DescriptorConfig(backend="netvlad", weights=only_features))
    torch.testing.assert_close(desc2.backbone.features[3][1].block[1][0].weight, ref["features.3.1.block.1.0.weight"])


def test_netvlad_layer_against_direct_formula():
    torch.manual_seed(1)
    layer = NetVLADLayer(4, 6)
    centres = torch.randn(4, 6)
    layer.init_from_centres(centres, alpha=3.0)
    fmap = torch.randn(2, 6, 3, 5)
    out = layer(fmap)
    x = torch.nn.functional.normalize(fmap, dim=1).flatten(2).transpose(1, 2)  # (B, N, D)
    ref = []
    for b in range(2):
        # soft assignment exp(-alpha |x - c|^2) normalised over clusters, as NetVLAD's init intends
        logits = -3.0 * ((x[b][:, None] - centres[None]) ** 2).sum(-1)
        a = torch.softmax(logits, dim=1)  # (N, K)
        v = torch.stack([(a[:, k:k + 1] * (x[b] - centres[k])).sum(0) for k in range(4)])
        v = torch.nn.functional.normalize(v, dim=1).flatten()
        ref.append(v / v.norm())
    torch.testing.assert_close(out, torch.stack(ref), atol=1e-5, rtol=1e-5)


def test_netvlad_backend_fit_describe(weights_file):
    cfg = DescriptorConfig(backend="netvlad", weights=weights_file, num_clusters=4, netvlad_input_size=(96, 64),
                           netvlad_stages=6, codebook_samples_per_frame=20)
    desc = create_descriptor(cfg)
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (60, 80, 3), dtype=np.uint8) for _ in range(3)]
    empty = FrameFeatures(np.zeros((0, 2), np.float32), np.zeros((0, 128), np.uint8), (80, 60))
    desc.fit([(im, empty) for im in images])
    out = desc.describe_batch(images, [empty] * 3)
    assert out.shape == (3, 4 * 112) and np.allclose(np.linalg.norm(out, axis=1), 1, atol=1e-5)
    again = create_descriptor(cfg)
    again.load_state(desc.state())
    np.testing.assert_allclose(again.describe(images[0], empty), out[0], atol=1e-5)


def _recipe():
    """The fixture's recipe module (tests/fixtures/loops/make_efficientnet_b0_reference.py)."""
    from autoloop.testing import load_module
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "fixtures" / "loops" / "make_efficientnet_b0_reference.py"
    return load_module(path)


def test_forward_matches_torchvision_efficientnet_b0(fixtures_dir, tmp_path):
    """Numbers, not only names: torchvision's own efficientnet_b0 (run once, stored with its recipe in
    tests/fixtures/loops/) and this one, on the same seeded weights and input, agree stage by stage."""
    ref = torch.load(fixtures_dir / "loops" / "efficientnet_b0_reference.pt", map_location="cpu", weights_only=True)
    recipe = _recipe()
    weights = {k: torch.from_numpy(v) for k, v in recipe.recipe_state_dict(zip(ref["keys"], ref["shapes"])).items()}
    weights.update(ref["bn_stats"])  # calibrated BatchNorm statistics (see the recipe)
    path = tmp_path / "tv.pth"
    torch.save(weights, path)  # a torchvision-format file
    model = EfficientNetB0().eval()
    load_backbone_weights(model, path)
    x = torch.from_numpy(recipe.recipe_input())
    torch.testing.assert_close(x, ref["input"], rtol=0, atol=0)
    with torch.no_grad():
        for stage in recipe.STAGES:
            got = model.forward_features(x, stage)
            want = ref[f"features_{stage}"]
            assert got.shape == want.shape
            assert (want[0] - want[1]).abs().max() > 0.1 * want.abs().max()  # the output depends on the input
            scale = want.abs().max().item()
            torch.testing.assert_close(got, want, rtol=0, atol=2e-5 * max(scale, 1.0), msg=f"stage {stage}")
        logits = model(x)
    torch.testing.assert_close(logits, ref["logits"], rtol=0, atol=2e-5 * max(ref["logits"].abs().max().item(), 1.0))
