"""Training transforms of ltnet.data.transforms: maps travel with the images, the photometric steps
touch only the images, the right-view ground truth is the forward-warped left one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from ltnet.data.formats import read_mask_png, read_pfm
from ltnet.data.transforms import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    ColorJitter,
    FixedCrop,
    LowResGroundTruth,
    MaxDisparity,
    Normalize,
    RandomCrop,
    RandomOcclusion,
    RightViewGroundTruth,
    eval_transform,
    paper_train_transform,
    train_transform,
)
from ltnet.ops import forward_warp


def _sample(height: int = 40, width: int = 64, seed: int = 0) -> dict:
    """Images, and maps whose values encode their own position, so crops can be checked."""
    g = torch.Generator().manual_seed(seed)
    rows = torch.arange(height, dtype=torch.float32).view(1, -1, 1).expand(1, height, width)
    cols = torch.arange(width, dtype=torch.float32).view(1, 1, -1).expand(1, height, width)
    position = rows * 1000 + cols
    left = torch.rand(3, height, width, generator=g)
    left[0] = position[0] / position.max()  # the red channel encodes the position too
    return {
        "left": left,
        "right": torch.rand(3, height, width, generator=g),
        "disp": position.clone() / 1000,
        "valid": (cols.long() % 3 != 0),
        "water": rows > height / 2,
        "name": "s",
    }


def _generator(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


class TestRandomCrop:
    def test_crops_every_map_at_the_same_place(self):
        sample = _sample()
        out = RandomCrop((16, 24), _generator(3))(sample)
        top, left = divmod(int(round(out["disp"][0, 0, 0].item() * 1000)), 1000)
        region = np.s_[:, top : top + 16, left : left + 24]
        for key in ("left", "right", "disp", "valid", "water"):
            assert out[key].shape[-2:] == (16, 24)
            torch.testing.assert_close(out[key], sample[key][region], msg=key)
        assert out["name"] == "s"

    def test_draws_every_position(self):
        sample = _sample(10, 12)
        crop = RandomCrop((8, 8), _generator(0))
        corners = (int(round(crop(sample)["disp"][0, 0, 0].item() * 1000)) for _ in range(200))
        seen = {divmod(corner, 1000) for corner in corners}
        assert seen == {(t, l) for t in range(3) for l in range(5)}

    def test_pads_a_small_sample_at_the_bottom_right_as_invalid(self):
        sample = _sample(10, 12)
        out = RandomCrop((16, 20), _generator())(sample)
        assert out["left"].shape == (3, 16, 20) and out["valid"].dtype == torch.bool
        torch.testing.assert_close(out["disp"][:, :10, :12], sample["disp"])
        assert not out["valid"][:, 10:].any() and not out["valid"][:, :, 12:].any()
        assert (out["disp"][:, 10:] == 0).all() and (out["left"][:, :, 12:] == 0).all()

    def test_does_not_modify_its_input(self):
        sample = _sample()
        before = {k: v.clone() for k, v in sample.items() if isinstance(v, torch.Tensor)}
        train_transform(generator=_generator(), crop_size=(16, 32), occlusion_prob=1.0)(sample)
        for key, value in before.items():
            torch.testing.assert_close(sample[key], value, msg=key)

    def test_rejects_a_bad_size(self):
        with pytest.raises(ValueError, match="RandomCrop: size must be"):
            RandomCrop((0, 5))


def test_fixed_crop_takes_the_bottom_right_like_the_published_sceneflow_test():
    sample = _sample(40, 64)
    out = FixedCrop((32, 48))(sample)
    torch.testing.assert_close(out["disp"], sample["disp"][:, 8:, 16:])


class TestColorJitter:
    def test_views_get_different_factors_and_maps_are_untouched(self):
        sample = _sample()
        sample["right"] = sample["left"].clone()
        out = ColorJitter(generator=_generator(1))(sample)
        assert not torch.allclose(out["left"], out["right"])
        for key in ("disp", "valid", "water"):
            assert out[key] is sample[key]
        for key in ("left", "right"):
            assert 0 <= out[key].min() and out[key].max() <= 1

    def test_symmetric_mode_gives_equal_views_equal_output(self):
        sample = _sample()
        sample["right"] = sample["left"].clone()
        out = ColorJitter(asymmetric=False, generator=_generator(1))(sample)
        torch.testing.assert_close(out["left"], out["right"])

    def test_unit_factors_are_the_identity(self):
        image = torch.rand(3, 5, 7, generator=_generator())
        torch.testing.assert_close(ColorJitter.apply(image, 1.0, 1.0, 1.0, 1.0), image)

    def test_factors_follow_torchvisions_definitions(self):
        image = torch.rand(3, 5, 7, generator=_generator()) * 0.5
        torch.testing.assert_close(ColorJitter.apply(image, 2.0, 1.0, 1.0, 1.0), (image * 2).clamp(0, 1))
        torch.testing.assert_close(ColorJitter.apply(image, 1.0, 2.0, 1.0, 1.0), image**2)
        grey = (image * torch.tensor([0.299, 0.587, 0.114]).view(3, 1, 1)).sum(0, keepdim=True)
        torch.testing.assert_close(ColorJitter.apply(image, 1.0, 1.0, 1.0, 0.0), grey.expand(3, -1, -1))
        flat = grey.mean().expand(3, 5, 7)
        torch.testing.assert_close(ColorJitter.apply(image, 1.0, 1.0, 0.0, 1.0), flat)


class TestRandomOcclusion:
    def test_fills_a_rectangle_of_the_right_image_with_its_mean_colour(self):
        sample = _sample(120, 160)
        out = RandomOcclusion(p=1.0, height=(30, 40), width=(20, 30), generator=_generator(2))(sample)
        changed = (out["right"] != sample["right"]).any(0)
        rows, cols = changed.any(1).nonzero()[:, 0], changed.any(0).nonzero()[:, 0]
        height, width = rows.max() - rows.min() + 1, cols.max() - cols.min() + 1
        assert 30 <= height <= 40 and 20 <= width <= 30
        patch = out["right"][:, rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
        torch.testing.assert_close(patch, sample["right"].mean((1, 2), keepdim=True).expand_as(patch))
        assert out["left"] is sample["left"] and out["disp"] is sample["disp"]

    def test_probability_zero_changes_nothing(self):
        sample = _sample()
        assert RandomOcclusion(p=0.0)(sample) is sample


class TestLowResGroundTruth:
    def test_takes_the_top_left_pixel_of_each_block(self):
        sample = RightViewGroundTruth()(_sample(40, 64))
        out = LowResGroundTruth(4)(sample)
        for key in ("disp", "valid", "disp_right", "valid_right"):
            torch.testing.assert_close(out[f"{key}_low"], sample[key][:, ::4, ::4], msg=key)
        assert out["valid_low"].dtype == torch.bool

    def test_raises_when_the_size_is_not_a_multiple(self):
        with pytest.raises(ValueError, match="multiple of 4, got 42x64"):
            LowResGroundTruth(4)(_sample(42, 64))


class TestRightViewGroundTruth:
    def test_equals_forward_warp_of_the_valid_left_pixels(self):
        sample = _sample(8, 32)
        sample["disp"] = torch.full((1, 8, 32), 3.4)
        sample["disp"][:, :, 20:] = 7.0  # a nearer surface: it wins where both land
        out = RightViewGroundTruth()(sample)
        source = torch.where(sample["valid"], sample["disp"], -1.0)
        warped, landed = forward_warp(source[None], to="right")
        torch.testing.assert_close(out["disp_right"], warped[0])
        torch.testing.assert_close(out["valid_right"], landed[0] > 0)
        assert out["valid_right"].dtype == torch.bool
        # Invalid left pixels do not land: column x of the right view gets x + round(d) only
        # from valid columns.
        assert not out["valid_right"][0, 0, 32 - 7 :].any()

    def test_keeps_a_right_disparity_the_sample_already_has(self):
        sample = _sample()
        sample["disp_right"] = torch.zeros(1, 40, 64)
        assert RightViewGroundTruth()(sample) is sample

    def test_matches_the_published_right_disparity_of_the_sceneflow_sample(self, shared_dir: Path):
        folder = shared_dir / "data" / "samples" / "sceneflow"
        if not folder.is_dir():
            pytest.skip(f"SceneFlow sample not found at {folder}")
        frame = "A-0032-0006"
        left = torch.from_numpy(read_pfm(folder / "disparity" / "left" / f"{frame}.pfm"))[None]
        right = torch.from_numpy(read_pfm(folder / "disparity" / "right" / f"{frame}.pfm"))[None]
        # The published right-view occlusion mask: 255 where the left view cannot see the pixel.
        mask = read_mask_png(folder / "occlusion" / "right" / f"{frame}.png")
        occluded = torch.from_numpy(mask > 0)[None]
        out = RightViewGroundTruth()(
            {"left": torch.zeros(3, *left.shape[-2:]), "disp": left, "valid": torch.ones_like(left, dtype=torch.bool)}
        )
        landed = out["valid_right"]
        assert landed[~occluded].float().mean() > 0.97
        assert landed[occluded].float().mean() < 0.2
        close = (out["disp_right"] - right).abs()[landed & ~occluded] < 1.0
        assert close.float().mean() > 0.99


class TestPipelines:
    def test_train_transform_gives_the_training_keys_and_shapes(self):
        out = train_transform(crop_size=(32, 48), generator=_generator())(_sample())
        shapes = {
            "left": (3, 32, 48),
            "right": (3, 32, 48),
            "disp": (1, 32, 48),
            "valid": (1, 32, 48),
            "disp_right": (1, 32, 48),
            "valid_right": (1, 32, 48),
            "water": (1, 32, 48),
            "disp_low": (1, 8, 12),
            "valid_low": (1, 8, 12),
            "disp_right_low": (1, 8, 12),
            "valid_right_low": (1, 8, 12),
        }
        for key, shape in shapes.items():
            assert tuple(out[key].shape) == shape, key
        assert out["left"].min() < 0  # ImageNet-normalised
        assert out["name"] == "s"

    def test_train_transform_is_reproducible_with_a_seeded_generator(self):
        first = train_transform(crop_size=(32, 48), occlusion_prob=0.5, generator=_generator(7))(_sample())
        second = train_transform(crop_size=(32, 48), occlusion_prob=0.5, generator=_generator(7))(_sample())
        for key, value in first.items():
            if isinstance(value, torch.Tensor):
                torch.testing.assert_close(value, second[key], msg=key)

    def test_paper_settings_crop_usvinland_to_320_by_640(self):
        out = paper_train_transform("usvinland", generator=_generator())(_sample(320, 640))
        assert out["left"].shape == (3, 320, 640) and out["disp_low"].shape == (1, 80, 160)

    def test_max_disparity_marks_larger_ground_truth_invalid(self):
        sample = _sample()
        out = MaxDisparity(20.0)(sample)
        assert not out["valid"][sample["disp"] >= 20].any()
        assert (out["disp"][sample["disp"] >= 20] == 0).all()

    def test_normalize_uses_imagenet_statistics(self):
        sample = {"left": torch.ones(3, 2, 2), "right": torch.zeros(3, 2, 2)}
        out = Normalize()(sample)
        mean, std = torch.tensor(IMAGENET_MEAN), torch.tensor(IMAGENET_STD)
        torch.testing.assert_close(out["left"][:, 0, 0], (1 - mean) / std)
        torch.testing.assert_close(out["right"][:, 0, 0], -mean / std)

    def test_eval_transform_normalises_the_full_frame(self):
        sample = _sample()
        out = eval_transform()(sample)
        assert out["left"].shape == sample["left"].shape and "disp_low" not in out
        torch.testing.assert_close(out["disp"], sample["disp"])
