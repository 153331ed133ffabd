"""The model reproduces upstream DPVO's own module outputs (``tests/fixtures/reference/dpvo_reference.pt``).

The fixture was produced by upstream's modules (provenance in ``tests/fixtures/README.md``); the
weights are random but carry upstream's exact key names, and they are loaded here through
``autoloop.load_model`` from both the plain and the DDP-prefixed state dict.

Tolerances are the claims the README makes: what is exact is compared bit for bit (normalisation,
patch extraction, neighbour indices), the rest to a max absolute error a little above what was
measured (float32; different BLAS builds reorder sums): see ``MAX_ABS_ERROR``.
"""

from __future__ import annotations

import json

import pytest
import torch

import autoloop
from autoloop.model.corr_block import CorrBlock, feature_pyramid
from autoloop.model.dpvo_net import DPVONet
from autoloop.model.encoder import normalize_images
from autoloop.ops.corr import corr, corr_reference
from autoloop.ops.neighbors import neighbors, neighbors_reference

#: largest absolute difference allowed per output; 0 means bit-identical. Measured on the
#: development machine (2-core x86, torch 2.13 CPU): fmap 3.0e-7, imap 1.5e-7 (values up to 1.9);
#: corr 1.9e-6 (kernel) and 5.7e-6 (reference) on values up to 15.6; update net 3.8e-6,
#: delta 1.6e-6, weight 4.8e-7 (values up to 4.7).
MAX_ABS_ERROR = {
    "images_norm": 0.0,
    "fmap": 3e-6, "imap": 3e-6,
    "gmap": 0.0, "imap_patches": 0.0, "patches": 0.0,
    "corr_level1": 8e-6, "corr_level4": 8e-6, "corr_out": 8e-6,
    "update_out_net": 5e-6, "update_out_delta": 5e-6, "update_out_weight": 5e-6,
}


def assert_close(actual, expected, name):
    key = name.split(" ")[0]
    assert actual.shape == expected.shape, f"{name}: shape {tuple(actual.shape)} != {tuple(expected.shape)}"
    assert actual.dtype == expected.dtype, f"{name}: dtype {actual.dtype} != {expected.dtype}"
    diff = (actual - expected).abs().max().item()
    limit = MAX_ABS_ERROR[key]
    if limit == 0.0:
        assert torch.equal(actual, expected), f"{name}: must be exact, max abs diff {diff:.3g}"
    else:
        assert diff <= limit, f"{name}: max abs diff {diff:.3g} > {limit:.1g}"


@pytest.fixture(scope="module", params=["state_dict", "state_dict_ddp"])
def loaded(request, reference_fixture, tmp_path_factory):
    """(model loaded from a .pth file holding the fixture's weights, the fixture)."""
    path = tmp_path_factory.mktemp("ckpt") / f"{request.param}.pth"
    torch.save(reference_fixture[request.param], path)
    model = autoloop.load_model(path)
    return model, reference_fixture


def test_state_dict_names_and_shapes_match_upstream(fixtures_dir):
    spec = json.loads((fixtures_dir / "reference" / "dpvo_state_dict.json").read_text())
    expected = {k: tuple(v["shape"]) for k, v in spec["state_dict"].items()}
    state = DPVONet().state_dict()
    got = {k: tuple(v.shape) for k, v in state.items()}
    assert set(got) == set(expected), (sorted(set(got) - set(expected)), sorted(set(expected) - set(got)))
    assert got == expected
    assert list(got) == list(expected), "state-dict order differs from upstream's"
    assert len(got) == spec["num_keys"] == 94
    assert sum(v.numel() for v in state.values()) == spec["total_parameters"] == 3_384_324
    assert all(v.dtype == torch.float32 for v in state.values())
    model = DPVONet()
    for prefix, count in spec["parameters_by_submodule"].items():
        module = model.get_submodule(prefix)
        assert sum(p.numel() for p in module.parameters()) == count, prefix


def test_normalisation(reference_fixture):
    fx = reference_fixture
    assert_close(normalize_images(fx["images_raw"]), fx["images_norm"], "images_norm")
    as_uint8 = normalize_images(fx["images_raw"].to(torch.uint8))
    assert as_uint8.dtype == torch.float32
    assert_close(as_uint8, fx["images_norm"], "images_norm from uint8")


def test_loaded_model_is_in_eval_mode(loaded):
    model, fx = loaded
    assert not model.training
    for key, value in model.state_dict().items():
        assert torch.equal(value, fx["state_dict"][key]), key


def test_encoders(loaded):
    model, fx = loaded
    with torch.no_grad():
        fmap, imap = model.patchify.encode(normalize_images(fx["images_raw"]))
    assert_close(fmap, fx["fmap"], "fmap")
    assert_close(imap, fx["imap"], "imap")


def test_patch_extraction(loaded):
    model, fx = loaded
    centroids = fx["patch_centroids"][None]  # (1, N, M, 2)
    with torch.no_grad():
        gmap, imap, patches, _ = model.patchify.extract(fx["fmap"], fx["imap"], centroids, fx["patch_disps"])
    assert_close(gmap, fx["gmap"], "gmap")
    assert_close(imap, fx["imap_patches"], "imap_patches")
    assert_close(patches, fx["patches"], "patches")


@pytest.mark.parametrize("op", [corr, corr_reference], ids=["corr", "corr_reference"])
def test_correlation_per_level(reference_fixture, op):
    fx = reference_fixture
    level1, level4 = feature_pyramid(fx["fmap"], (1, 4))
    assert level4.shape[-2:] == (6, 8)
    out1 = op(fx["gmap"], level1, fx["corr_coords"], fx["corr_kk"], fx["corr_jj"], 3)
    out4 = op(fx["gmap"], level4, fx["corr_coords"] / 4, fx["corr_kk"], fx["corr_jj"], 3)
    assert_close(out1, fx["corr_level1"], "corr_level1")
    assert_close(out4, fx["corr_level4"], "corr_level4")


def test_corr_block(reference_fixture):
    fx = reference_fixture
    block = CorrBlock(fx["fmap"], fx["gmap"], radius=3, dropout=0.2, levels=(1, 4))
    assert_close(block(fx["corr_kk"], fx["corr_jj"], fx["corr_coords"]), fx["corr_out"], "corr_out")


@pytest.mark.parametrize("op", [neighbors, neighbors_reference], ids=["neighbors", "neighbors_reference"])
def test_neighbours_exact(reference_fixture, op):
    fx = reference_fixture
    ix, jx = op(fx["update_kk"], fx["update_jj"])
    assert ix.dtype == jx.dtype == torch.int64
    assert torch.equal(ix, fx["update_neighbors_ix"])
    assert torch.equal(jx, fx["update_neighbors_jx"])


def test_update_operator(loaded):
    model, fx = loaded
    net_in = fx["update_in_net"].clone()
    with torch.no_grad():
        net, delta, weight = model.update(
            net_in, fx["update_in_inp"], fx["update_in_corr"], fx["update_ii"], fx["update_jj"], fx["update_kk"]
        )
    assert torch.equal(net_in, fx["update_in_net"]), "the update operator changed its input in place"
    assert_close(net, fx["update_out_net"], "update_out_net")
    assert_close(delta, fx["update_out_delta"], "update_out_delta")
    assert_close(weight, fx["update_out_weight"], "update_out_weight")
