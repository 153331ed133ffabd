"""Global descriptors: RootSIFT, k-means, VLAD against direct re-derivations; plug-in registry."""

import numpy as np
import pytest

from autoloop.loops.config import DescriptorConfig
from autoloop.loops.descriptors import (GlobalDescriptor, VladSift, available_descriptors, create_descriptor, kmeans,
                                        register_descriptor, vlad_aggregate)
from autoloop.loops.features import FrameFeatures, root_sift
from autoloop.loops.pipeline.retrieval import SimilarityCalibration


def test_root_sift_is_hellinger():
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, 255, (2, 5, 128)).astype(np.uint8)
    ra, rb = root_sift(a), root_sift(b)
    np.testing.assert_allclose(np.linalg.norm(ra, axis=1), 1.0, rtol=1e-6)
    pa = a / a.sum(1, keepdims=True)
    pb = b / b.sum(1, keepdims=True)
    np.testing.assert_allclose((ra * rb).sum(1), np.sqrt(pa * pb).sum(1), rtol=1e-5)
    assert np.all(root_sift(np.zeros((2, 128))) == 0)


def test_kmeans_recovers_separated_blobs():
    rng = np.random.default_rng(1)
    centres = rng.normal(size=(4, 8)) * 10
    pts = np.concatenate([c + 0.1 * rng.normal(size=(200, 8)) for c in centres])
    got = kmeans(pts, 4, 20, seed=0)
    # every true centre has a found centre within the blob spread (assignment-free check)
    dist = np.linalg.norm(centres[:, None] - got[None], axis=2)
    assert np.all(dist.min(1) < 0.1) and len(set(dist.argmin(1))) == 4
    np.testing.assert_array_equal(got, kmeans(pts, 4, 20, seed=0))  # seeded
    with pytest.raises(ValueError, match="at least k"):
        kmeans(pts[:3], 4, 5, 0)


def _vlad_reference(x, c, power):
    k, d = c.shape
    out = np.zeros((k, d))
    for v in x:
        a = int(np.argmin(((c - v) ** 2).sum(1)))
        out[a] += v - c[a]
    out = np.sign(out) * np.abs(out) ** power
    for r in range(k):
        n = np.linalg.norm(out[r])
        if n > 0:
            out[r] /= n
    out = out.ravel()
    return out / np.linalg.norm(out)


def test_vlad_matches_loop_reference():
    rng = np.random.default_rng(2)
    x = root_sift(rng.integers(0, 100, (300, 128)))
    c = root_sift(rng.integers(0, 100, (8, 128)))
    for power in (0.5, 1.0):
        np.testing.assert_allclose(vlad_aggregate(x, c, power), _vlad_reference(x, c, power), atol=2e-5)
    assert np.all(vlad_aggregate(np.zeros((0, 128), np.float32), c) == 0)


def _features(rng, n):
    return FrameFeatures(rng.random((n, 2)).astype(np.float32) * 100, rng.integers(0, 80, (n, 128)).astype(np.uint8),
                         (100, 100))


def test_vlad_sift_backend_state_round_trip():
    rng = np.random.default_rng(3)
    cfg = DescriptorConfig(num_clusters=8, codebook_samples_per_frame=50)
    frames = [_features(rng, 120) for _ in range(6)]
    a = create_descriptor(cfg)
    assert isinstance(a, VladSift) and not a.is_fitted and a.dim == 8 * 128
    a.fit([(None, f) for f in frames])
    b = create_descriptor(cfg)
    b.load_state(a.state())
    np.testing.assert_array_equal(a.describe(None, frames[0]), b.describe(None, frames[0]))
    batch = a.describe_batch([None] * 3, frames[:3])
    np.testing.assert_allclose(np.linalg.norm(batch, axis=1), 1.0, rtol=1e-5)
    with pytest.raises(ValueError, match="shape"):
        create_descriptor(DescriptorConfig(num_clusters=4)).load_state(a.state())
    with pytest.raises(ValueError, match="only 5 SIFT descriptors"):
        create_descriptor(cfg).fit([(None, _features(rng, 5))])


def test_registry_accepts_a_third_backend():
    @register_descriptor("test-mean")
    class MeanDescriptor(GlobalDescriptor):
        dim = 128
        is_fitted = True

        def fit(self, samples):
            pass

        def state(self):
            return {}

        def load_state(self, state):
            pass

        def describe(self, image, features):
            v = features.descriptors.astype(np.float32).mean(0)
            return v / np.linalg.norm(v)

    from autoloop.loops.descriptors import base as descriptors

    try:
        assert "test-mean" in available_descriptors() and {"vlad-sift", "netvlad"} <= set(available_descriptors())
        object.__setattr__(cfg := DescriptorConfig(), "backend", "test-mean")  # the Literal lists built-ins only
        d = create_descriptor(cfg)
        assert isinstance(d, MeanDescriptor)
        assert d.describe(None, _features(np.random.default_rng(0), 10)).shape == (128,)
    finally:
        descriptors._REGISTRY.pop("test-mean", None)


def test_similarity_calibration():
    cal = SimilarityCalibration.fit(np.array([0.35, 0.4, 0.45]), np.array([-0.1, 0.0, 0.1]))
    assert (cal.unrelated, cal.reference) == pytest.approx((0.0, 0.4))
    np.testing.assert_allclose(cal.apply(np.array([0.0, 0.3, 0.4])), [0.0, 0.75, 1.0])
    assert SimilarityCalibration.from_array(cal.to_array()) == cal
    assert SimilarityCalibration.fit(np.array([0.1]), np.array([0.2])) == SimilarityCalibration()  # degenerate
