"""DPVO's augmentation: each operation against OpenCV / numpy, seeding, and zoom geometry."""

import cv2
import numpy as np
import pytest
import torch

from autoloop.sampling import AugmentConfig
from autoloop.sampling.augment import augment_clip

ONLY_COLOR = dict(zoom_prob=0.0, color_prob=1.0, brightness=0.0, contrast=0.0, saturation=0.0, hue=0.0,
                  grayscale_prob=0.0, invert_prob=0.0)


def random_clip(seed, n=3, h=24, w=32):
    g = np.random.default_rng(seed)
    images = torch.tensor(g.integers(0, 256, size=(n, 3, h, w)), dtype=torch.float32)
    inv = torch.tensor(g.uniform(0.1, 2.0, size=(n, h, w)), dtype=torch.float32)
    K = torch.tensor([[30.0, 31.0, 16.0, 12.0]] * n)
    return images, inv, K


def run(cfg, seed=0, clip=None):
    images, inv, K = clip if clip is not None else random_clip(1)
    return augment_clip(images, inv, K, cfg, torch.Generator().manual_seed(seed))


def to_bgr_u8(images):
    return images.permute(0, 2, 3, 1).numpy().astype(np.uint8)


def test_disabled_is_identity_and_draws_are_seeded():
    clip = random_clip(0)
    out = run(AugmentConfig(enabled=False), clip=clip)
    assert all(torch.equal(a, b) for a, b in zip(out[:3], clip))
    a = run(AugmentConfig(color_prob=1.0, zoom_prob=1.0), seed=4, clip=clip)
    b = run(AugmentConfig(color_prob=1.0, zoom_prob=1.0), seed=4, clip=clip)
    c = run(AugmentConfig(color_prob=1.0, zoom_prob=1.0), seed=5, clip=clip)
    assert all(torch.equal(x, y) for x, y in zip(a[:3], b[:3])) and a[3] == b[3]
    assert not torch.equal(a[0], c[0])


def test_colour_transform_is_shared_by_all_frames():
    images, inv, K = random_clip(2)
    images[2] = images[0]
    for seed in range(4):
        out, _, _, rec = run(AugmentConfig(color_prob=1.0, zoom_prob=0.0), seed, (images, inv, K))
        assert rec["color"] and torch.equal(out[2], out[0]) and not torch.equal(out[0], images[0])


def test_brightness_against_numpy():
    images, inv, K = random_clip(3)
    out, _, _, rec = run(AugmentConfig(**{**ONLY_COLOR, "brightness": 0.4}), 1, (images, inv, K))
    expected = np.clip(np.round(np.clip(images.numpy() / 255 * rec["brightness"], 0, 1) * 255), 0, 255)
    assert rec["brightness"] != 1.0
    np.testing.assert_allclose(out.numpy(), expected, atol=1e-3)


def test_saturation_zero_and_grayscale_match_opencv_gray():
    images, inv, K = random_clip(4)
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in to_bgr_u8(images)])
    out, *_ = run(AugmentConfig(**{**ONLY_COLOR, "grayscale_prob": 1.0}), 0, (images, inv, K))
    for c in range(3):
        assert np.abs(out[:, c].numpy() - gray).max() <= 1.0  # OpenCV rounds in fixed point


def test_invert():
    images, inv, K = random_clip(5)
    out, *_ = run(AugmentConfig(**{**ONLY_COLOR, "invert_prob": 1.0}), 0, (images, inv, K))
    np.testing.assert_allclose(out.numpy(), 255.0 - images.numpy(), atol=1e-3)


def test_hue_shift_matches_opencv_hsv():
    images, inv, K = random_clip(6)
    out, _, _, rec = run(AugmentConfig(**{**ONLY_COLOR, "hue": 0.06}), 3, (images, inv, K))
    shift = rec["hue"]
    assert abs(shift) > 0.005
    expected = []
    for f in to_bgr_u8(images):
        hsv = cv2.cvtColor(f.astype(np.float32) / 255, cv2.COLOR_BGR2HSV)  # H in degrees
        hsv[..., 0] = np.mod(hsv[..., 0] + 360.0 * shift, 360.0)
        expected.append(cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR) * 255)
    diff = np.abs(out.permute(0, 2, 3, 1).numpy() - np.stack(expected))
    assert np.percentile(diff, 99) <= 1.5 and diff.max() <= 3.0


def test_contrast_uses_the_mean_gray_of_the_whole_clip():
    images, inv, K = random_clip(7)
    images[1] *= 0.3  # a dark frame changes every frame's result (the mean is shared)
    out, _, _, rec = run(AugmentConfig(**{**ONLY_COLOR, "contrast": 0.4}), 2, (images, inv, K))
    rgb = images.numpy()[:, ::-1] / 255
    mean = (0.299 * rgb[:, 0] + 0.587 * rgb[:, 1] + 0.114 * rgb[:, 2]).mean()
    c = rec["contrast"]
    expected = np.round(np.clip(c * np.round(rgb * 255) / 255 + (1 - c) * mean, 0, 1) * 255)[:, ::-1]
    np.testing.assert_allclose(out.numpy(), expected, atol=1.0)


@pytest.mark.parametrize("seed", range(3))
def test_zoom_keeps_intrinsics_consistent_with_the_pixels(seed):
    """A smooth image: the augmented image at K' X equals the original at K X for a 3-D point X,
    to DPVO's intrinsics approximation (s·c instead of s·(c + ½) − ½: under 0.25 px here)."""
    h, w = 48, 64
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pattern = lambda uu, vv: 120 + 60 * np.sin(uu / 7.0) + 50 * np.cos(vv / 5.0)  # noqa: E731
    img = torch.tensor(np.stack([pattern(u, v)] * 3)[None], dtype=torch.float32)
    inv = torch.tensor((1 + u / w)[None], dtype=torch.float32)
    K = torch.tensor([[50.0, 50.0, 32.0, 24.0]])
    out, inv_out, K_out, rec = augment_clip(img, inv, K, AugmentConfig(color_prob=0.0, zoom_prob=1.0),
                                            torch.Generator().manual_seed(seed))
    s = rec["zoom"]
    assert 1.0 < s <= 2**0.5 and out.shape == img.shape and inv_out.shape == inv.shape
    fx, fy, cx, cy = K_out[0].tolist()
    assert fx == pytest.approx(50 * s) and fy == pytest.approx(50 * s)
    rng = np.random.default_rng(seed)
    for _ in range(20):
        X = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.2, 0.2), 1.0])
        u0, v0 = 50 * X[0] + 32, 50 * X[1] + 24
        u1, v1 = fx * X[0] + cx, fy * X[1] + cy
        got = out[0, 0, int(round(v1)), int(round(u1))].item()
        want = pattern(u0 + (round(u1) - u1) / s, v0 + (round(v1) - v1) / s)
        assert abs(got - want) < 6.0  # slope <= 12 levels/px, error <= 0.3 px plus bicubic error
        # inverse depth: nearest sample of the original at the same scene point
        assert inv_out[0, int(round(v1)), int(round(u1))].item() == pytest.approx(1 + u0 / w, abs=1.5 / (s * w) + 0.02)
