"""Synthetic stereo pairs of ltnet.data.synthetic: exact geometry, consistent views, reproducible."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

from ltnet.data.synthetic import SyntheticConfig, SyntheticStereo, SyntheticStereoDataset, scenes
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
    return cv2.remap(image, columns.astype(np.float32), rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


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

    @pytest.mark.parametrize(
        "overrides,match",
        [
            ({"max_disp": 0}, "max_disp must be in"),
            ({"width": 8}, "height and width must be >= 16"),
            ({"num_shapes": (5, 2)}, "num_shapes must be"),
            ({"max_slope": 0.7}, "max_slope"),
        ],
    )
    def test_config_rejects_bad_values(self, overrides, match):
        with pytest.raises(ValueError, match=match):
            SyntheticConfig(**overrides)


# ----------------------------------------------------------------------------- generator v2
# scene="v2" (ltnet.data.synthetic.scenes): each element is rendered and both views are checked against
# each other with the ground truth, as above.

V2_SEEDS = (0, 1, 2)


def _v2(**overrides) -> SyntheticStereo:
    return SyntheticStereo(SyntheticConfig(scene="v2", **overrides))


@pytest.fixture(scope="module")
def v2_pairs() -> dict[str, list[dict]]:
    """Three 256 x 512 pairs (max_disp 192) of each layout."""
    return {layout: [_v2(layout=layout).generate(seed) for seed in V2_SEEDS] for layout in scenes.LAYOUTS}


def _warp_error(pair: dict, view: str = "left") -> np.ndarray:
    """|other clean view sampled at the ground-truth match - this clean view|, max over channels,
    on the view's non-occluded pixels."""
    W = pair["disp"].shape[1]
    if view == "left":
        columns = np.arange(W, dtype=np.float32)[None, :] - pair["disp"]
        warped, target, mask = _sample_at(pair["right_clean"], columns), pair["left_clean"], pair["nocc"]
    else:
        columns = np.arange(W, dtype=np.float32)[None, :] + pair["disp_right"]
        warped, target, mask = _sample_at(pair["left_clean"], columns), pair["right_clean"], pair["nocc_right"]
    return np.abs(warped - target).max(-1)[mask]


def _scene_and_render(config: SyntheticConfig, seed: int) -> tuple[scenes.Scene, dict]:
    scene = scenes.build_scene(config, np.random.default_rng(seed), scenes.natural_pyramids(()))
    return scene, scenes.render(scene)


@pytest.mark.parametrize("layout", scenes.LAYOUTS)
class TestV2Geometry:
    def test_right_image_warped_by_ground_truth_reproduces_left_on_non_occluded_pixels(self, v2_pairs, layout):
        for pair in v2_pairs[layout]:
            for view in ("left", "right"):
                error = _warp_error(pair, view)
                # As for v1, only texture interpolation differs: textures carry pixel-scale
                # detail, shown at up to 1.6 texels per pixel along the rows, and bilinear
                # sampling of it in this test is inexact. Measured on these seeds, both views:
                # mean 1.4e-3..1.1e-2, 90th percentile <= 0.026, 99th <= 0.071, max <= 0.70
                # (texture edges within a surface: box creases, shadow and paint edges); v1 on
                # 8 seeds: mean up to 0.013, 99th percentile up to 0.055.
                assert error.mean() < 0.02 and np.percentile(error, 99) < 0.12, (view, error.mean())
                assert np.percentile(error, 90) < 0.05

    def test_right_ground_truth_at_the_match_equals_left_ground_truth(self, v2_pairs, layout):
        for pair in v2_pairs[layout]:
            columns = np.arange(pair["disp"].shape[1], dtype=np.float32)[None, :] - pair["disp"]
            error = np.abs(_sample_at(pair["disp_right"], columns) - pair["disp"])[pair["nocc"]]
            # Exact on planes; on curved surfaces the right disparity is not linear between
            # the two pixels around the match, most of all near silhouettes. Measured: 99th
            # percentile <= 0.022 px, 99.9th <= 0.19 px, max <= 0.76 px.
            assert np.percentile(error, 99) < 0.04 and np.percentile(error, 99.9) < 0.3 and error.max() < 1.5

    def test_forward_warp_of_left_ground_truth_agrees_with_right_ground_truth(self, v2_pairs, layout):
        for pair in v2_pairs[layout]:
            warped, landed = forward_warp(torch.from_numpy(pair["disp"])[None, None], to="right")
            warped, landed = warped[0, 0].numpy(), landed[0, 0].numpy() > 0
            visible = pair["nocc_right"]
            # Surfaces wider in the right view than in the left leave forward-warp holes
            # (measured 96.6..99.2 % landed; v1's planes: > 98 %).
            assert landed[visible].mean() > 0.95
            error = np.abs(warped - pair["disp_right"])[visible & landed]
            assert (error < 0.5).mean() > 0.98 and np.median(error) < 0.05

    def test_disparities_are_dense_and_in_range(self, v2_pairs, layout):
        for pair in v2_pairs[layout]:
            for key in ("disp", "disp_right"):
                d = pair[key]
                assert d.dtype == np.float32 and d.shape == (256, 512)
                assert np.isfinite(d).all() and d.min() >= 0 and d.max() < 192
            for key in ("layer", "layer_right"):
                assert pair[key].dtype == np.int16 and pair[key].min() >= 0

    def test_scenes_have_many_surfaces_and_occlusions(self, v2_pairs, layout):
        for pair in v2_pairs[layout]:
            assert len(np.unique(pair["layer"])) >= 8
            assert 0.5 < pair["nocc"].mean() < 0.99 and 0.5 < pair["nocc_right"].mean() < 0.99


class TestV2Exactness:
    def test_with_magnified_textures_the_warp_is_exact(self):
        # Textures at 0.15-0.2 texels per pixel leave interpolation almost nothing to get wrong:
        # what is left is the geometry (measured mean 2.6e-4..1.3e-3, 99th pct <= 0.011, a
        # tenth of the normal textures'; a grazing wall indoors compresses texels back to 1.6
        # a pixel, hence the flying layout).
        generator = _v2(layout="flying", texture_density=(0.15, 0.2), photometric=False)
        for seed in V2_SEEDS:
            error = _warp_error(generator.generate(seed))
            assert error.mean() < 2.5e-3 and np.percentile(error, 99) < 0.02

    def test_nocc_matches_the_analytic_occlusion_of_a_sphere_before_a_plane(self):
        # Independent expectation, in float64: a left pixel's point P is non-occluded iff the
        # right camera sees it (the segment to the camera misses the sphere; for the sphere's
        # own points: they face the camera), its match lies inside the right image, and the
        # right rays of the two columns around the match meet the same surface as P.
        H, W, f, b = 96, 160, 120.0, 0.6
        camera = scenes.Camera(H, W, f, (W - 1) / 2, (H - 1) / 2, b)
        flat = scenes.Material(scenes.Texture(np.full((32, 32, 3), 0.5, np.float32)), 1.0)
        centre, radius, z_plane = np.array([0.1, -0.05, 1.6]), 0.45, 5.0
        shapes = [scenes.Plane([0, 0, z_plane], np.eye(3), flat), scenes.Sphere(centre, np.eye(3), radius, flat)]
        out = scenes.render(scenes.Scene(camera=camera, shapes=shapes, shadows=False))

        def on_sphere(origin, x, y):  # do the rays through pixels (x, y) from origin hit the sphere?
            D = np.stack([(x - camera.cx) / f, (y - camera.cy) / f, np.ones_like(x, float)], -1)
            oc = centre - origin
            bq, a = D @ oc, (D**2).sum(-1)
            disc = bq**2 - a * (oc @ oc - radius**2)
            return disc >= 0, D, (bq - np.sqrt(np.maximum(disc, 0))) / a

        left_origin, right_origin = np.zeros(3), np.array([b, 0.0, 0.0])
        yy, xx = np.mgrid[0:H, 0:W].astype(float)
        sphere, D, t = on_sphere(left_origin, xx, yy)
        P = D * np.where(sphere, t, z_plane)[..., None]
        seg = right_origin - P
        s = np.clip(((centre - P) * seg).sum(-1) / (seg**2).sum(-1), 0, 1)
        blocked = ((P + s[..., None] * seg - centre) ** 2).sum(-1) < radius**2
        seen = np.where(sphere, ((P - centre) * seg).sum(-1) > 0, ~blocked)
        x_right = f * (P[..., 0] - b) / P[..., 2] + camera.cx
        lo, hi = np.floor(x_right), np.ceil(x_right)
        same = (on_sphere(right_origin, lo, yy)[0] == sphere) & (on_sphere(right_origin, hi, yy)[0] == sphere)
        expected = seen & same & (lo >= 0) & (hi <= W - 1)
        np.testing.assert_array_equal(out["layer"], np.where(sphere, 1, 0))
        assert (~expected).sum() > 500 and (sphere & ~seen).sum() > 50 and (~sphere & ~seen).sum() > 200
        # float32 rendering against float64 geometry may disagree only on tangent rays.
        mismatch = out["nocc"] != expected
        assert mismatch.sum() <= 2, np.argwhere(mismatch)

    def test_disparity_is_f_b_over_depth_for_a_plane(self):
        camera = scenes.Camera(32, 48, 40.0, 23.5, 15.5, 0.5)
        flat = scenes.Material(scenes.Texture(np.full((32, 32, 3), 0.5, np.float32)), 1.0)
        normal = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
        axes = np.array([np.cross([0, 1.0, 0], normal), np.cross(normal, np.cross([0, 1.0, 0], normal)), normal])
        axes[0] /= np.linalg.norm(axes[0])
        axes[1] /= np.linalg.norm(axes[1])
        out = scenes.render(scenes.Scene(camera=camera, shapes=[scenes.Plane(normal * 4.0, axes, flat)]))
        xx, yy = np.meshgrid(np.arange(48.0), np.arange(32.0))
        # 1/Z on the plane n . P = 4 along ray ((x - cx) / f, (y - cy) / f, 1), from each camera.
        for key, ox in (("disp", 0.0), ("disp_right", 0.5)):
            nD = np.einsum("c,chw->hw", normal, np.stack([(xx - 23.5) / 40, (yy - 15.5) / 40, np.ones_like(xx)]))
            expected = 40.0 * 0.5 * nD / (4.0 - normal[0] * ox)
            np.testing.assert_allclose(out[key], expected, rtol=1e-5)


class TestV2Elements:
    @pytest.mark.parametrize("kind", scenes.OBJECT_KINDS)
    def test_each_object_kind_renders_consistently_in_both_views(self, kind):
        generator = _v2(layout="flying", objects=(kind,), num_objects=(15, 15), photometric=False)
        for seed in (3, 4):
            scene, _ = _scene_and_render(generator.config, seed)
            assert (
                sum(
                    type(s).__name__.lower() in (kind, "heightfield" if kind == "bumps" else kind) for s in scene.shapes
                )
                >= 10
            )
            pair = generator.generate(seed)
            error = _warp_error(pair)
            # Measured per kind on these seeds: mean 1.3e-3..0.013, 99th percentile <= 0.064
            # (the busiest is seed 3's backdrop, whatever the kind); disparities below.
            assert error.mean() < 0.025 and np.percentile(error, 99) < 0.1, (kind, error.mean())
            columns = np.arange(512, dtype=np.float32)[None, :] - pair["disp"]
            d_error = np.abs(_sample_at(pair["disp_right"], columns) - pair["disp"])[pair["nocc"]]
            assert np.percentile(d_error, 99) < 0.03, kind  # measured <= 0.015

    def test_outdoor_ground_disparity_grows_linearly_downwards_and_the_sky_is_at_zero(self):
        config = SyntheticConfig(scene="v2", layout="outdoor")
        tested = 0
        for seed in range(6):
            scene, out = _scene_and_render(config, seed)
            assert isinstance(scene.shapes[0], scenes.Plane) and scene.sky is not None
            d, layer = out["disp"], out["layer"]
            ground = (layer == 1) & out["nocc"]
            if ground.sum() < 2000:  # hidden behind near objects
                continue
            tested += 1
            yy, xx = np.nonzero(ground)
            # A plane's disparity is affine in (x, y): a + b x + c y with c > 0 (downwards).
            A = np.stack([np.ones(yy.size), xx, yy], 1)
            coef, *_ = np.linalg.lstsq(A, d[yy, xx], rcond=None)
            assert np.abs(A @ coef - d[yy, xx]).max() < 1e-3 * d[yy, xx].max()
            assert coef[2] > 0.05 and coef[2] > 5 * abs(coef[1])
            # Its nearest point (the image bottom) is at the configured fraction of the top.
            assert d[yy, xx].max() <= 192 * config.disp_top[1]
            sky = layer == 0
            assert sky.mean() > 0.02 and (d[sky] == 0).all() and (out["disp_right"][out["layer_right"] == 0] == 0).all()
            # The sky is above the ground in every column that shows both.
            for x in np.unique(xx)[::37]:
                rows = np.nonzero(sky[:, x])[0]
                if rows.size:
                    assert rows.max() < yy[xx == x].min()
        assert tested >= 4

    def test_disparity_histogram_spans_the_configured_range(self):
        generator = _v2(height=128, width=256, max_disp=64)
        d = np.concatenate([generator.generate(seed)["disp"].ravel() for seed in range(24)]) / 64
        # Measured: 1.4 % above 0.7 max_disp, 59 % below 0.2, 16 % below 0.05, max 0.93.
        assert (d > 0.7).mean() > 0.005 and (d < 0.2).mean() > 0.3 and (d < 0.05).mean() > 0.05
        assert d.max() > 0.9 and d.max() < 1

    def test_poles_and_wires_stand_outdoors(self):
        config = SyntheticConfig(scene="v2", layout="outdoor", num_objects=(0, 0))
        found = 0
        for seed in range(12):
            scene, out = _scene_and_render(config, seed)
            thin = [
                k + 1
                for k, s in enumerate(scene.shapes)
                if isinstance(s, scenes.Cylinder) and s.radius < 2 * s.origin[2] / scene.camera.focal
            ]
            visible = np.isin(out["layer"], thin) & out["nocc"]
            found += visible.sum() > 20
        assert found >= 3
        off = SyntheticConfig(scene="v2", layout="outdoor", num_objects=(0, 0), poles=False)
        for seed in range(4):
            scene, _ = _scene_and_render(off, seed)
            assert not [s for s in scene.shapes if isinstance(s, scenes.Cylinder)]

    def test_indoor_rooms_are_closed_boxes_with_furniture(self):
        config = SyntheticConfig(scene="v2", layout="indoor")
        for seed in range(3):
            scene, out = _scene_and_render(config, seed)
            planes = [s for s in scene.shapes if type(s) is scenes.Plane]
            assert len(planes) == 5 and scene.sky is None and (out["layer"] >= 0).all()
            # The room's planes cover the image borders (nothing is seen through it).
            assert np.isin(out["layer"][[0, -1]], range(5)).mean() > 0.3

    def test_shadows_darken_only_receivers_and_agree_between_views(self):
        config = SyntheticConfig(scene="v2", layout="outdoor", materials="diffuse")
        checked = shadowed = 0
        for seed in range(3):
            scene = scenes.build_scene(config, np.random.default_rng(seed))
            scene.exposure = None  # one exposure for both renders
            lit = scenes.render(scene)
            scene.shadows = False
            dark = scenes.render(scene)
            np.testing.assert_array_equal(lit["disp"], dark["disp"])
            changed = np.abs(lit["left_clean"] - dark["left_clean"]).max(-1) > 1e-6
            assert changed.any() and (lit["left_clean"] <= dark["left_clean"] + 1e-6).all()
            assert np.isin(lit["layer"][changed], [1]).all()  # the ground receives them
            # The shadowed points are shadowed in the right view too (a function of the point).
            columns = np.arange(512, dtype=np.float32)[None, :] - lit["disp"]
            changed_right = np.abs(lit["right_clean"] - dark["right_clean"]).max(-1) > 1e-6
            at_match = _sample_at(changed_right.astype(np.float32), columns)
            inner = changed & lit["nocc"] & (cv2.erode(changed.astype(np.uint8), np.ones((3, 5), np.uint8)) > 0)
            checked += inner.sum()
            shadowed += (at_match[inner] > 0.99).sum()
        # Light through a cut-out's holes can make 1-pixel spots that one view samples and the
        # other misses (measured: all of 11,257 pixels agree here; 2 in 8,400 did elsewhere).
        assert checked > 1000 and shadowed > 0.995 * checked

    def test_highlights_and_reflections_differ_between_views_only_in_the_final_images(self):
        neutral = dict(
            gain=(1.0, 1.0),
            bias=0.0,
            gamma=(1.0, 1.0),
            blur_prob=0.0,
            noise_sigma=(0.0, 0.0),
            vignetting=(0.0, 0.0),
            white_balance=0.0,
            jpeg_prob=0.0,
            grey_prob=0.0,
        )
        diffuse = _v2(layout="outdoor", materials="diffuse", **neutral)
        full = _v2(layout="outdoor", materials="all", **neutral)
        water_seeds = []
        for seed in range(40):  # the first three scenes with much water in view
            scene, out = _scene_and_render(full.config, seed)
            if scene.water is not None and (out["layer"] == 1).mean() > 0.1:
                water_seeds.append(seed)
            if len(water_seeds) == 3:
                break
        water_seen = 0
        for seed in water_seeds:
            pair = full.generate(seed)
            np.testing.assert_array_equal(pair["left_clean"], diffuse.generate(seed)["left_clean"])
            extra = np.abs(pair["left"] - pair["left_clean"]).max(-1)
            water = pair["layer"] == 1
            water_seen += (extra[water] > 0.02).mean() > 0.2
            # The final images disagree where the clean ones agree: view-dependent light.
            columns = np.arange(512, dtype=np.float32)[None, :] - pair["disp"]
            final = np.abs(_sample_at(pair["right"], columns) - pair["left"]).max(-1)
            clean = np.abs(_sample_at(pair["right_clean"], columns) - pair["left_clean"]).max(-1)
            region = water & pair["nocc"]
            assert final[region].mean() > 2 * clean[region].mean()
            flat = diffuse.generate(seed)
            np.testing.assert_allclose(flat["left"], flat["left_clean"], atol=1e-6)
        assert len(water_seeds) == 3 and water_seen >= 2

    def test_materials_none_leaves_texture_colours_unshaded(self):
        generator = _v2(layout="flying", materials="none", photometric=False)
        scene, out = _scene_and_render(generator.config, 0)
        assert scene.shading == "none"
        # Unshaded: a plane with a flat texture shows the texture's colour exactly.
        camera = scenes.Camera(16, 16, 20.0, 7.5, 7.5, 0.1)
        flat = scenes.Material(scenes.Texture(np.full((32, 32, 3), 0.25, np.float32)), 1.0)
        plain = scenes.render(
            scenes.Scene(camera=camera, shapes=[scenes.Plane([0, 0, 3.0], np.eye(3), flat)], shading="none")
        )
        np.testing.assert_allclose(plain["left_clean"], 0.25, atol=1e-6)

    def test_greyscale_scenes_have_equal_channels(self):
        generator = _v2(grey_prob=1.0, height=64, width=128, max_disp=32)
        for seed in range(3):
            pair = generator.generate(seed)
            for key in ("left", "right", "left_clean", "right_clean"):
                np.testing.assert_array_equal(pair[key][..., 0], pair[key][..., 1])
                np.testing.assert_array_equal(pair[key][..., 0], pair[key][..., 2])

    def test_camera_effects_are_drawn_per_view(self):
        generator = _v2(jpeg_prob=1.0, vignetting=(0.3, 0.4), height=64, width=128, max_disp=32, grey_prob=0.0)
        pair = generator.generate(1)
        for view in ("left", "right"):
            image = pair[view]
            assert 0 <= image.min() and image.max() <= 1 and image.dtype == np.float32
            # 8-bit JPEG: values on the 1/255 grid.
            np.testing.assert_allclose(image * 255, np.rint(image * 255), atol=1e-3)
            assert np.abs(image - pair[view + "_clean"]).mean() > 2e-3
        assert not np.array_equal(pair["left"] - pair["left_clean"], pair["right"] - pair["right_clean"])

    def test_textures_have_detail_to_match(self):
        # The 1 px-shift measure of test_the_background_has_detail_to_match, over the pixels
        # off the sky (the sky is legitimately textureless). Measured median 0.025, min 0.012.
        generator = _v2()
        detail = []
        for seed in range(8):
            pair = generator.generate(seed)
            mask = pair["nocc"] & (pair["disp"] > 0)
            columns = np.arange(512, dtype=np.float32)[None, :] - pair["disp"] - 1.0
            detail.append(np.abs(_sample_at(pair["right_clean"], columns) - pair["left_clean"]).mean(-1)[mask].mean())
        assert np.median(detail) > 0.012, detail

    def test_runs_without_natural_textures(self):
        pair = SyntheticStereo(SyntheticConfig(scene="v2", height=64, width=96, max_disp=32), textures=()).generate(5)
        assert pair["left"].std() > 0.01


class TestV2Supersampling:
    """supersample_prob: scenes rendered larger and area-averaged down, as a camera integrates."""

    @pytest.mark.parametrize("layout", scenes.LAYOUTS)
    def test_both_views_agree_with_the_ground_truth_but_at_mixed_edge_pixels(self, layout):
        generator = _v2(layout=layout, supersample_prob=1.0, supersample=(2.0, 2.0))
        for seed in V2_SEEDS[:2]:
            pair = generator.generate(seed)
            assert pair["left"].shape == (256, 512, 3) and pair["disp"].shape == (256, 512)
            assert pair["nocc"].dtype == bool and pair["layer"].dtype == np.int16
            assert 0 <= pair["disp"].min() and pair["disp"].max() < 192
            for view in ("left", "right"):
                error = _warp_error(pair, view)
                # Measured on 2 seeds of each layout: mean <= 0.012, 90th percentile <= 0.022
                # (as without supersampling), 99th <= 0.19: the pixels that straddle a depth
                # step mix two surfaces, in different proportions in the two views.
                assert error.mean() < 0.02 and np.percentile(error, 90) < 0.05, (view, error.mean())
                assert np.percentile(error, 99) < 0.3

    def test_disparities_come_down_with_the_image(self):
        # The same scene drawn at 2x: its largest disparity is still below max_disp, and the
        # nearest surfaces keep their share of the range (the scene is drawn for the larger size).
        plain = _v2(layout="indoor").generate(5)
        supersampled = _v2(layout="indoor", supersample_prob=1.0, supersample=(2.0, 2.0)).generate(5)
        for pair in (plain, supersampled):
            assert pair["disp"].max() < 192 and np.percentile(pair["disp"], 99) > 192 * 0.2

    def test_probability_zero_draws_nothing_so_scenes_are_unchanged(self):
        one = _v2(supersample_prob=0.0, supersample=(1.0, 1.0)).generate(7)
        other = _v2(supersample_prob=0.0, supersample=(2.0, 3.0)).generate(7)
        for key in one:
            np.testing.assert_array_equal(one[key], other[key])


class TestV2Textureless:
    """flat_prob: foreground objects with a near-uniform colour, shaded like any other."""

    def test_both_views_agree_with_the_ground_truth(self):
        generator = _v2(layout="flying", flat_prob=1.0)
        for seed in V2_SEEDS[:2]:
            pair = generator.generate(seed)
            for view in ("left", "right"):
                error = _warp_error(pair, view)
                # The bounds of the plain v2 scenes: shading is the same in both views.
                assert error.mean() < 0.02 and np.percentile(error, 90) < 0.05, (view, error.mean())

    def test_objects_lose_their_texture(self):
        # Texture energy (mean |horizontal difference| of the clean left view, away from depth
        # steps) over the same seeds with and without; the scenes differ (the draw shifts the
        # random stream) and the backgrounds keep their texture, so compare sums. Measured:
        # 0.150 against 0.219 (flying and indoor, seeds 0-2).
        def energy(pair: dict) -> float:
            image, disp = pair["left_clean"].mean(-1), pair["disp"]
            smooth = np.abs(np.diff(disp, axis=1)) < 0.5
            return float(np.abs(np.diff(image, axis=1))[smooth].mean())

        totals = {}
        for flat_prob in (0.0, 1.0):
            totals[flat_prob] = sum(
                energy(_v2(layout=layout, flat_prob=flat_prob).generate(seed))
                for layout in ("flying", "indoor")
                for seed in V2_SEEDS
            )
        assert totals[1.0] < 0.8 * totals[0.0], totals

    def test_a_probability_outside_0_1_is_refused(self):
        with pytest.raises(ValueError, match="flat_prob must be"):
            SyntheticConfig(scene="v2", flat_prob=1.5)


class TestV2Reproducibility:
    def test_same_seed_gives_the_same_pair(self, v2_pairs):
        again = _v2(layout="indoor").generate(V2_SEEDS[0])
        for key, value in v2_pairs["indoor"][0].items():
            np.testing.assert_array_equal(again[key], value, err_msg=key)

    def test_different_seeds_give_different_pairs(self, v2_pairs):
        assert not np.array_equal(v2_pairs["outdoor"][0]["disp"], v2_pairs["outdoor"][1]["disp"])

    def test_same_seed_gives_the_same_batch_with_and_without_workers(self):
        kwargs = dict(length=4, seed=11, height=64, width=128, max_disp=32, scene="v2")
        serial = next(iter(DataLoader(SyntheticStereoDataset(**kwargs), batch_size=4)))
        workers = next(iter(DataLoader(SyntheticStereoDataset(**kwargs), batch_size=4, num_workers=2)))
        for key in ("left", "right", "disp", "disp_right", "nocc"):
            torch.testing.assert_close(serial[key], workers[key], rtol=0, atol=0, msg=key)

    def test_layouts_other_than_chosen_are_not_drawn(self):
        for seed in range(4):
            scene, _ = _scene_and_render(SyntheticConfig(scene="v2", layout="flying"), seed)
            assert scene.sky is None and len([s for s in scene.shapes if type(s) is scenes.Plane]) == 1


class TestV2Config:
    def test_the_default_is_still_v1(self):
        assert SyntheticConfig().scene == "layers"

    def test_dataset_args_arrive_as_lists_and_become_tuples(self):
        from ltnet.train.config import parse_key_value

        key, value = parse_key_value('objects=["box", "cutout"]')
        config = SyntheticConfig(scene="v2", **{key: value})
        assert config.objects == ("box", "cutout")
        ds = SyntheticStereoDataset(length=1, height=64, width=128, max_disp=32, scene="v2", objects=value)
        assert ds[0]["left"].shape == (3, 64, 128)

    @pytest.mark.parametrize(
        "overrides,match",
        [
            ({"scene": "v3"}, "scene must be"),
            ({"layout": "moon"}, "layout must be"),
            ({"layout_weights": (1.0, 1.0)}, "layout_weights must be"),
            ({"layout_weights": (0.0, 0.0, 0.0)}, "layout_weights must be"),
            ({"objects": ("teapot",)}, "objects must be"),
            ({"objects": ()}, "objects must be"),
            ({"materials": "glossy"}, "materials must be"),
            ({"disp_top": (0.0, 1.0)}, "disp_top must be"),
            ({"disp_top": (0.5, 1.5)}, "disp_top must be"),
            ({"ground_disp": (0.8, 0.2)}, "ground_disp must be"),
            ({"disp_power": 0.0}, "disp_power must be"),
            ({"fov": (5.0, 60.0)}, "fov must be"),
            ({"fov": (40.0, 170.0)}, "fov must be"),
            ({"texture_density": (0.0, 1.0)}, "texture_density must be"),
            ({"grey_prob": 1.5}, "grey_prob must be"),
            ({"jpeg_prob": -0.1}, "jpeg_prob must be"),
            ({"vignetting": (0.2, 1.0)}, "vignetting must be"),
            ({"white_balance": -0.1}, "white_balance must be"),
            ({"jpeg_quality": (50, 101)}, "jpeg_quality must be"),
            ({"num_objects": (5, 2)}, "num_objects must be"),
            ({"supersample": (0.5, 2.0)}, "supersample must be"),
            ({"supersample_prob": 1.5}, "supersample_prob must be"),
        ],
    )
    def test_config_rejects_bad_values(self, overrides, match):
        with pytest.raises(ValueError, match=match):
            SyntheticConfig(**overrides)
