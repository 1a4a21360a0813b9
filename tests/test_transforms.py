"""Training / evaluation transforms: same crop window everywhere, scale jitter (dense and sparse),
colour jitter (symmetric / asymmetric), normalisation, collation, determinism by seed and worker."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sg_stereo.data.transforms import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ColorJitter,
    EvalTransform,
    StereoTransform,
    collate,
    denormalize,
    normalization_for_backbone,
    normalize,
)

H, W = 40, 64


def coord_sample(h: int = H, w: int = W) -> dict:
    """Images whose channels encode (x, y); disparity = x + 100 y; a patterned valid mask."""
    yy, xx = np.mgrid[0:h, 0:w]
    left = np.stack([xx, yy, np.zeros_like(xx)], axis=-1).astype(np.uint8)
    right = np.stack([xx, yy, np.ones_like(xx)], axis=-1).astype(np.uint8)
    return {
        "name": "coords",
        "left": left,
        "right": right,
        "disparity": (xx + 100.0 * yy).astype(np.float32),
        "valid": (xx + yy) % 3 != 0,
        "obj_map": ((xx * 7 + yy) % 5).astype(np.uint8),
    }


def random_sample(seed: int = 0, h: int = H, w: int = W) -> dict:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8)
    return {"left": img, "right": img.copy(), "disparity": rng.uniform(1, 30, (h, w)).astype(np.float32),
            "valid": np.ones((h, w), bool)}


# ---------------------------------------------------------------------------------- cropping
@pytest.mark.parametrize("seed", range(4))
def test_crop_same_window_for_images_and_maps(seed):
    t = StereoTransform(crop_size=(16, 24), color=None, normalize="0-255", seed=seed)
    out = t(coord_sample())
    x0, y0 = int(out["left"][0, 0, 0]), int(out["left"][1, 0, 0])
    yy, xx = np.mgrid[y0 : y0 + 16, x0 : x0 + 24]
    assert out["left"].shape == (3, 16, 24)
    assert out["left"].dtype == torch.float32
    np.testing.assert_array_equal(out["left"][0].numpy(), xx)
    np.testing.assert_array_equal(out["left"][1].numpy(), yy)
    np.testing.assert_array_equal(out["right"][0].numpy(), xx)  # same window on the right image
    np.testing.assert_array_equal(out["right"][1].numpy(), yy)
    np.testing.assert_array_equal(out["disparity"].numpy(), xx + 100.0 * yy)
    np.testing.assert_array_equal(out["valid"].numpy(), (xx + yy) % 3 != 0)
    np.testing.assert_array_equal(out["obj_map"].numpy(), (xx * 7 + yy) % 5)
    assert out["name"] == "coords"


def test_y_jitter_moves_only_the_right_window():
    t = StereoTransform(crop_size=(16, 24), color=None, normalize="0-255", y_jitter=2, seed=0)
    offsets = set()
    for _ in range(30):
        out = t(coord_sample())
        dy = int(out["right"][1, 0, 0]) - int(out["left"][1, 0, 0])
        assert abs(dy) <= 2
        assert int(out["right"][0, 0, 0]) == int(out["left"][0, 0, 0])
        offsets.add(dy)
    assert len(offsets) > 1


def test_smaller_than_crop_is_padded_invalid():
    t = StereoTransform(crop_size=(48, 80), color=None, normalize="0-255")
    out = t(coord_sample())
    assert out["left"].shape == (3, 48, 80)
    assert not out["valid"][H:, :].any()
    assert not out["valid"][:, W:].any()


def test_accepts_torch_chw_input():
    s = coord_sample()
    ts = {k: (torch.from_numpy(v).permute(2, 0, 1) if k in ("left", "right") else torch.from_numpy(v))
          for k, v in s.items() if k != "name"}
    a = StereoTransform(crop_size=(16, 24), color=None, seed=3)(ts)
    b = StereoTransform(crop_size=(16, 24), color=None, seed=3)(s)
    for k in ("left", "right", "disparity", "valid"):
        assert torch.equal(a[k], b[k])


# ---------------------------------------------------------------------------------- determinism
def test_deterministic_given_seed():
    outs = []
    for seed in (7, 7, 8):
        t = StereoTransform(crop_size=(16, 24), scale_range=(-0.2, 0.4), stretch_prob=0.8, seed=seed)
        outs.append([t(random_sample(i)) for i in range(3)])
    for a, b in zip(outs[0], outs[1]):
        for k in a:
            assert torch.equal(a[k], b[k])
    assert any(not torch.equal(a["left"], c["left"]) for a, c in zip(outs[0], outs[2]))
    # an explicit generator overrides the internal one
    t = StereoTransform(crop_size=(16, 24))
    r1 = t(random_sample(), rng=np.random.default_rng(5))
    r2 = t(random_sample(), rng=np.random.default_rng(5))
    assert torch.equal(r1["left"], r2["left"])


class _ListDataset(torch.utils.data.Dataset):
    def __init__(self, transform):
        self.transform = transform

    def __len__(self):
        return 4

    def __getitem__(self, i):
        return self.transform(coord_sample())


def test_dataloader_workers_deterministic_and_different():
    # scale (1, 1) = exact x2 upsampling: OpenCV runs in the workers as well as here (a regression
    # test for the fork deadlock of an inherited OpenCV thread pool; timeout instead of a hang).
    t = StereoTransform(crop_size=(8, 8), scale_range=(1.0, 1.0), color=None, normalize="0-255", seed=0)
    t(coord_sample())  # the main-process state must not leak into the workers

    def run(seed):
        g = torch.Generator().manual_seed(seed)
        dl = torch.utils.data.DataLoader(_ListDataset(t), batch_size=1, num_workers=2, generator=g,
                                         collate_fn=collate, timeout=60)
        epoch1 = [(int(b["left"][0, 0, 0, 0]), int(b["left"][0, 1, 0, 0])) for b in dl]
        epoch2 = [(int(b["left"][0, 0, 0, 0]), int(b["left"][0, 1, 0, 0])) for b in dl]
        return epoch1, epoch2

    a1, a2 = run(0)
    b1, b2 = run(0)
    assert a1 == b1
    assert a2 == b2  # reproducible for a given seed
    assert a1 != a2  # a new epoch draws new crops
    assert a1[0] != a1[1]  # worker 0 and worker 1 draw different crops from identical inputs


# ---------------------------------------------------------------------------------- scale jitter
def test_dense_scale_jitter_scales_disparity_by_width():
    s = random_sample()
    s["disparity"][:] = 10.0
    t = StereoTransform(crop_size=None, scale_range=(0.5, 0.5), stretch_prob=1.0, max_stretch=0.3, color=None, seed=0)
    out = t(s)
    h, w = out["disparity"].shape
    assert (h, w) == out["left"].shape[1:]
    assert abs(h / H - w / W) > 0.01  # stretched: the x and y scales differ
    np.testing.assert_allclose(out["disparity"].numpy(), 10.0 * w / W, rtol=1e-5)
    assert out["valid"].all()


def test_dense_scale_valid_shrinks_around_invalid():
    s = random_sample()
    s["valid"][10:12, 20:22] = False
    t = StereoTransform(crop_size=None, scale_range=(1.0, 1.0), color=None)
    out = t(s)
    assert out["disparity"].shape == (2 * H, 2 * W)
    v = out["valid"].numpy()
    assert not v[20:24, 40:44].any()
    assert v[:15].all()


def test_sparse_scale_jitter_scatters_points():
    h, w = 20, 30
    s = random_sample(h=h, w=w)
    s["disparity"][:] = 0
    s["valid"][:] = False
    pts = [(2, 3, 5.0), (10, 7, 8.0), (15, 29, 12.0)]
    for y, x, d in pts:
        s["disparity"][y, x], s["valid"][y, x] = d, True
    t = StereoTransform(crop_size=None, scale_range=(1.0, 1.0), color=None, sparse=True)
    out = t(s)
    v, d = out["valid"].numpy(), out["disparity"].numpy()
    assert v.shape == (40, 60)
    assert v.sum() == 3  # no interpolation: exactly the three points
    for y, x, dd in pts:
        assert v[2 * y, 2 * x]
        assert d[2 * y, 2 * x] == 2 * dd
    # downscaling: two points on one target pixel -> the closer (larger disparity) wins
    s["disparity"][:] = 0
    s["valid"][:] = False
    s["disparity"][4, 4], s["valid"][4, 4] = 3.0, True
    s["disparity"][4, 5], s["valid"][4, 5] = 7.0, True  # round(2.5) == round(2.0) == 2
    out = StereoTransform(crop_size=None, scale_range=(-1.0, -1.0), color=None, sparse=True)(s)
    assert out["valid"].sum() == 1
    assert out["disparity"][2, 2] == 3.5


def test_max_disp_reapplied_after_scaling():
    s = random_sample()
    s["disparity"][:] = 20.0
    t = StereoTransform(crop_size=(16, 16), scale_range=(1.0, 1.0), color=None, max_disp=30)
    out = t(s)
    assert not out["valid"].any()  # 40 px after x2 scaling is beyond max_disp


# ---------------------------------------------------------------------------------- colour
def test_symmetric_and_asymmetric_color_jitter():
    sym = StereoTransform(crop_size=(16, 24), asymmetric_prob=0.0, normalize="0-255", seed=1)
    asym = StereoTransform(crop_size=(16, 24), asymmetric_prob=1.0, normalize="0-255", seed=1)
    for i in range(3):
        a = sym(random_sample(i))
        assert torch.equal(a["left"], a["right"])
        b = asym(random_sample(i))
        assert not torch.equal(b["left"], b["right"])
        assert b["left"].min() >= 0
        assert b["left"].max() <= 255


def test_color_jitter_operations():
    img = np.full((2, 2, 3), 100.0, np.float32)
    img[0, 0] = (200, 50, 10)
    base = {"order": np.arange(4), "brightness": 1.0, "contrast": 1.0, "saturation": 1.0, "hue": 0.0,
            "gamma": 1.0, "gain": 1.0}
    np.testing.assert_allclose(ColorJitter.apply(img, base), img)
    np.testing.assert_allclose(ColorJitter.apply(img, {**base, "brightness": 1.5})[1, 1], 150.0)
    gray = ColorJitter.apply(img, {**base, "saturation": 0.0})
    assert np.allclose(gray[..., 0], gray[..., 1])
    assert np.allclose(gray[..., 1], gray[..., 2])
    flat = np.full((2, 2, 3), 80.0, np.float32)  # grey pixels do not change hue
    np.testing.assert_allclose(ColorJitter.apply(flat, {**base, "hue": 0.1}), flat, atol=1e-3)
    np.testing.assert_allclose(
        ColorJitter.apply(flat, {**base, "gamma": 2.0}), 255.0 * (80 / 255.0) ** 2, rtol=1e-5
    )


def test_eraser_changes_only_the_right_image():
    s = random_sample(3, h=120, w=160)
    t = StereoTransform(crop_size=None, color=None, eraser_prob=1.0, normalize="0-255")
    out = t(s)
    assert torch.equal(out["left"], torch.from_numpy(s["left"]).permute(2, 0, 1).float())
    assert not torch.equal(out["right"], torch.from_numpy(s["right"]).permute(2, 0, 1).float())


# ---------------------------------------------------------------------------------- normalisation
def test_normalize_modes():
    mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1) * 255
    x = mean.expand(3, 2, 2).clone()
    assert torch.allclose(normalize(x, "imagenet"), torch.zeros(3, 2, 2), atol=1e-5)
    one_std = (mean + torch.tensor(IMAGENET_STD).view(3, 1, 1) * 255).expand(2, 3, 2, 2)
    assert torch.allclose(normalize(one_std, "imagenet"), torch.ones(2, 3, 2, 2), atol=1e-5)
    u8 = torch.randint(0, 256, (3, 4, 5), dtype=torch.uint8)
    out = normalize(u8, "0-255")
    assert out.dtype == torch.float32
    assert torch.equal(out, u8.float())
    assert torch.allclose(denormalize(normalize(u8, "imagenet"), "imagenet"), u8.float(), atol=1e-3)
    with pytest.raises(ValueError, match="mode"):
        normalize(u8, "unit")
    assert normalization_for_backbone("igev") == "0-255"
    assert normalization_for_backbone("psmnet") == "imagenet"


def test_eval_transform():
    s = coord_sample()
    out = EvalTransform(normalize="imagenet")(s)
    assert out["left"].shape == (3, H, W)
    assert out["left"].dtype == torch.float32
    expected = normalize(torch.from_numpy(s["left"]).permute(2, 0, 1), "imagenet")
    assert torch.allclose(out["left"], expected, atol=1e-5)  # numpy path == normalize()
    assert torch.equal(out["disparity"], torch.from_numpy(s["disparity"]))
    assert torch.equal(out["valid"], torch.from_numpy(s["valid"]))
    out = EvalTransform(normalize="0-255", max_disp=150)(s)
    assert torch.equal(out["valid"], torch.from_numpy(s["valid"] & (s["disparity"] < 150) & (s["disparity"] > 0)))


def test_collate():
    t = StereoTransform(crop_size=(8, 16))
    batch = collate([t(coord_sample()) for _ in range(3)])
    assert batch["left"].shape == (3, 3, 8, 16)
    assert batch["valid"].shape == (3, 8, 16)
    assert batch["valid"].dtype == torch.bool
    assert batch["name"] == ["coords"] * 3
    e = EvalTransform()
    with pytest.raises(ValueError, match="different shapes"):
        collate([e(coord_sample()), e(coord_sample(20, 30))])
