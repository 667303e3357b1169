"""Synthetic stereo pairs of ltnet.data.synthetic: exact geometry, consistent views, reproducible."""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from ltnet.data.synthetic import SyntheticConfig, SyntheticStereo, SyntheticStereoDataset
from ltnet.data.transforms import train_transform
from ltnet.ops import forward_warp

SEEDS = (0, 1, 2)


@pytest.fixture(scope="module")
def generator() -> SyntheticStereo:
    return SyntheticStereo()


@pytest.fixture(scope="module")
def pairs(generator) -> list[dict]:
    return [generator.generate(seed) for seed in SEEDS]


def _sample_at(image: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """image (H, W[, C]) sampled bilinearly at (row, columns[row, x]) for every pixel."""
    rows = np.repeat(np.arange(columns.shape[0], dtype=np.float32)[:, None], columns.shape[1], 1)
    return cv2.remap(
        image, columns.astype(np.float32), rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


class TestGeometry:
    def test_right_image_warped_by_ground_truth_reproduces_left_on_non_occluded_pixels(self, pairs):
        for pair in pairs:
            columns = np.arange(pair["disp"].shape[1], dtype=np.float32)[None, :] - pair["disp"]
            warped = _sample_at(pair["right_clean"], columns)
            error = np.abs(warped - pair["left_clean"]).max(-1)[pair["nocc"]]
            # Only texture interpolation differs. Textures carry pixel-scale grain and are shown
            # at up to 1.6 texels per pixel, so each view's resampling aliases a little
            # differently: measured mean 1.6e-3..5.5e-3, 99th percentile <= 0.028 on these seeds,
            # far below the photometric differences between the views (gains of +-20 %).
            assert error.mean() < 8e-3 and np.percentile(error, 99) < 0.04 and error.max() < 0.15

    def test_the_background_has_detail_to_match(self, generator):
        # The background is most of the pixels: a 1 px error there must show in the images. A
        # first training run on scenes whose backgrounds were mostly smooth (median 0.0075 on
        # these seeds) learned the disparity prior instead of matching.
        detail = []
        for seed in range(8):
            pair = generator.generate(seed)
            background = pair["nocc"] & (pair["layer"] == 0)
            columns = np.arange(pair["disp"].shape[1], dtype=np.float32)[None, :] - pair["disp"] - 1.0
            warped = _sample_at(pair["right_clean"], columns)
            detail.append(np.abs(warped - pair["left_clean"]).mean(-1)[background].mean())
        assert np.median(detail) > 0.012, detail

    def test_left_image_warped_by_right_ground_truth_reproduces_right(self, pairs):
        for pair in pairs:
            columns = np.arange(pair["disp"].shape[1], dtype=np.float32)[None, :] + pair["disp_right"]
            warped = _sample_at(pair["left_clean"], columns)
            error = np.abs(warped - pair["right_clean"]).max(-1)[pair["nocc_right"]]
            assert error.mean() < 8e-3 and np.percentile(error, 99) < 0.04  # as for the left view

    def test_right_ground_truth_at_the_match_equals_left_ground_truth(self, pairs):
        # Exact: both neighbours of the match lie on the same plane, which is linear in x'.
        for pair in pairs:
            columns = np.arange(pair["disp"].shape[1], dtype=np.float32)[None, :] - pair["disp"]
            at_match = _sample_at(pair["disp_right"], columns)
            np.testing.assert_allclose(at_match[pair["nocc"]], pair["disp"][pair["nocc"]], atol=2e-3)

    def test_forward_warp_of_left_ground_truth_agrees_with_right_ground_truth(self, pairs):
        for pair in pairs:
            warped, landed = forward_warp(torch.from_numpy(pair["disp"])[None, None], to="right")
            warped, landed = warped[0, 0].numpy(), landed[0, 0].numpy() > 0
            visible = pair["nocc_right"]
            assert landed[visible].mean() > 0.98
            error = np.abs(warped - pair["disp_right"])[visible & landed]
            # Rounding to whole target columns differs from the renderer's only along edges.
            assert (error < 0.5).mean() > 0.99 and np.median(error) < 0.05

    def test_disparities_are_dense_and_below_max_disp(self, pairs, generator):
        for pair in pairs:
            for key in ("disp", "disp_right"):
                assert pair[key].dtype == np.float32 and pair[key].shape == (256, 512)
                assert 0 <= pair[key].min() and pair[key].max() < generator.config.max_disp
            assert (pair["layer"] >= 0).all() and (pair["layer_right"] >= 0).all()

    def test_scenes_have_many_layers_and_occlusions(self, pairs):
        for pair in pairs:
            assert len(np.unique(pair["layer"])) >= 4
            assert 0.5 < pair["nocc"].mean() < 0.995


class TestImages:
    def test_images_are_rgb_in_unit_range(self, pairs):
        for pair in pairs:
            for key in ("left", "right", "left_clean", "right_clean"):
                assert pair[key].shape == (256, 512, 3) and pair[key].dtype == np.float32
                assert 0 <= pair[key].min() and pair[key].max() <= 1

    def test_photometric_step_changes_each_view_differently(self, pairs):
        for pair in pairs:
            change_left = np.abs(pair["left"] - pair["left_clean"]).mean()
            change_right = np.abs(pair["right"] - pair["right_clean"]).mean()
            assert change_left > 1e-3 and change_right > 1e-3 and change_left != change_right

    def test_without_photometric_step_the_pair_is_the_clean_one(self):
        config = SyntheticConfig(height=64, width=96, max_disp=32, photometric=False)
        pair = SyntheticStereo(config).generate(4)
        np.testing.assert_array_equal(pair["left"], pair["left_clean"])

    def test_runs_without_natural_textures(self):
        pair = SyntheticStereo(SyntheticConfig(height=64, width=96, max_disp=32), textures=()).generate(5)
        assert pair["left"].std() > 0.01

    def test_generates_a_256x512_pair_in_well_under_300_ms_of_cpu(self, generator):
        generator.generate(100)  # warm-up
        times = []
        for seed in range(101, 104):
            start = time.process_time()
            generator.generate(seed)
            times.append(time.process_time() - start)
        assert np.median(times) < 0.3


class TestReproducibility:
    def test_same_seed_gives_the_same_pair(self, generator, pairs):
        again = generator.generate(SEEDS[0])
        for key, value in pairs[0].items():
            np.testing.assert_array_equal(again[key], value, err_msg=key)

    def test_different_seeds_give_different_pairs(self, pairs):
        assert not np.array_equal(pairs[0]["disp"], pairs[1]["disp"])

    def test_same_seed_gives_the_same_batch_with_and_without_workers(self):
        kwargs = dict(length=4, seed=11, height=64, width=128, max_disp=32)
        serial = next(iter(DataLoader(SyntheticStereoDataset(**kwargs), batch_size=4)))
        again = next(iter(DataLoader(SyntheticStereoDataset(**kwargs), batch_size=4)))
        workers = next(iter(DataLoader(SyntheticStereoDataset(**kwargs), batch_size=4, num_workers=2)))
        for key in ("left", "right", "disp", "disp_right", "nocc"):
            torch.testing.assert_close(serial[key], again[key], rtol=0, atol=0, msg=key)
            torch.testing.assert_close(serial[key], workers[key], rtol=0, atol=0, msg=key)
        assert serial["name"] == workers["name"] == [f"synthetic/11/{i:06d}" for i in range(4)]
        other = next(iter(DataLoader(SyntheticStereoDataset(**{**kwargs, "seed": 12}), batch_size=4)))
        assert not torch.equal(serial["disp"], other["disp"])


class TestDataset:
    def test_yields_the_sample_format_of_the_real_datasets(self):
        ds = SyntheticStereoDataset(length=2, seed=0, clean=True, height=64, width=128, max_disp=32)
        sample = ds[1]
        assert sample["left"].shape == (3, 64, 128) and sample["left"].dtype == torch.float32
        for key in ("disp", "disp_right"):
            assert sample[key].shape == (1, 64, 128) and sample[key].dtype == torch.float32
        for key in ("valid", "valid_right", "nocc", "nocc_right"):
            assert sample[key].dtype == torch.bool and sample[key].shape == (1, 64, 128)
        assert sample["valid"].all() and "left_clean" in sample
        assert sample["name"] == "synthetic/0/000001"

    def test_train_transform_keeps_the_exact_right_ground_truth(self):
        transform = train_transform(crop_size=(32, 64), generator=torch.Generator().manual_seed(0))
        ds = SyntheticStereoDataset(length=1, height=64, width=128, max_disp=32, transform=transform)
        sample = ds[0]
        assert sample["disp_right"].shape == (1, 32, 64) and sample["valid_right"].all()
        assert sample["disp_low"].shape == (1, 8, 16)

    def test_index_out_of_range_raises_index_error(self):
        with pytest.raises(IndexError, match="index 3 out of range for 3 items"):
            SyntheticStereoDataset(length=3, height=32, width=64, max_disp=16)[3]

    @pytest.mark.parametrize("overrides,match", [
        ({"max_disp": 0}, "max_disp must be in"),
        ({"width": 8}, "height and width must be >= 16"),
        ({"num_shapes": (5, 2)}, "num_shapes must be"),
        ({"max_slope": 0.7}, "max_slope"),
    ])
    def test_config_rejects_bad_values(self, overrides, match):
        with pytest.raises(ValueError, match=match):
            SyntheticConfig(**overrides)
