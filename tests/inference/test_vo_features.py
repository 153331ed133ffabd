"""The VO's feature ring buffers: what ``FeatureMemory.store`` writes."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from autoloop.inference.features import FeatureMemory, _full_batch_stride


def _encoder_like_map(C=16, h=24, w=32, seed=0):
    """(1, C, h, w) channels-last, sliced out of a (1, 1, C, h, w) view as the VO gets it."""
    g = torch.Generator().manual_seed(seed)
    dense = torch.randn(1, C, h, w, generator=g).contiguous(memory_format=torch.channels_last)
    return dense.view(1, 1, C, h, w)[0]


def test_store_writes_both_pyramid_levels_as_pooling_the_plain_map():
    fmap = _encoder_like_map()
    assert fmap.stride(0) != fmap.numel()  # the batch stride avg_pool2d would transpose for
    memory = FeatureMemory(3, 4, (24, 32), dim=8, match_dim=16, patch_size=3, device="cpu", dtype=torch.float32)
    gmap, imap = torch.randn(4, 16, 3, 3), torch.randn(4, 8)
    memory.store(4, fmap, gmap, imap)  # slot 4 -> ring position 1
    level1, level4 = memory.pyramid()
    plain = fmap.contiguous()
    assert torch.equal(level1[0, 1], plain[0])
    assert torch.equal(level4[0, 1], F.avg_pool2d(plain, 4, 4)[0])
    assert torch.equal(memory.gmap_[1], gmap) and torch.equal(memory.imap_[1], imap)
    assert not memory.fmap1_[[0, 2]].any()


def test_full_batch_stride_is_a_view_and_leaves_other_layouts_alone():
    fmap = _encoder_like_map()
    fixed = _full_batch_stride(fmap)
    assert fixed.data_ptr() == fmap.data_ptr() and torch.equal(fixed, fmap)
    assert fixed.stride() == (fmap.numel(), *fmap.stride()[1:])
    plain = fmap.contiguous()
    assert _full_batch_stride(plain) is plain
    two = torch.randn(2, 4, 5, 6).contiguous(memory_format=torch.channels_last)
    assert _full_batch_stride(two) is two
