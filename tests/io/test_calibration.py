"""ltnet.io.calibration: the Calibration object, calibration files, disparity -> depth -> points."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ltnet.data.formats import DataFormatError
from ltnet.io.calibration import (
    CALIBRATION_FORMATS,
    MIN_DISPARITY_PX,
    Calibration,
    depth_from_disparity,
    point_cloud_from_depth,
    read_calibration,
    read_middlebury_calib,
)

MOTORCYCLE = Path("middlebury2014") / "trainingQ" / "Motorcycle" / "calib.txt"
# A Middlebury calib.txt for 70 x 40 images: f 500, principal point (30, 20), doffs 4, 150 mm.
SMALL_CALIB = (
    "cam0=[500 0 30; 0 500 20; 0 0 1]\ncam1=[500 0 34; 0 500 20; 0 0 1]\n"
    "doffs=4\nbaseline=150\nwidth=70\nheight=40\nndisp=32\n"
)


class TestReadMiddleburyCalib:
    def test_parses_motorcycle_calib(self, samples):
        calib = read_middlebury_calib(samples / MOTORCYCLE)
        assert calib["focal"] == pytest.approx(999.421)
        assert calib["baseline"] == pytest.approx(193.001)
        assert calib["baseline_m"] == pytest.approx(0.193001)
        assert calib["doffs"] == pytest.approx(32.778)
        assert calib["ndisp"] == 70 and isinstance(calib["ndisp"], int)
        assert (calib["width"], calib["height"]) == (741, 497)
        assert calib["cam1"].shape == (3, 3) and calib["cam1"][0, 2] == pytest.approx(326.96)
        assert (calib["cx"], calib["cy"]) == (pytest.approx(294.182), pytest.approx(252.932))

    def test_calib_raises_naming_the_file_on_bad_matrix(self, tmp_path):
        path = tmp_path / "calib.txt"
        path.write_text("cam0=[1 0 2; 0 1]\nbaseline=100\n")
        with pytest.raises(DataFormatError, match=r"calib.txt:1: cam0 must be a 3x3 matrix"):
            read_middlebury_calib(path)

    def test_calib_raises_when_baseline_missing(self, tmp_path):
        path = tmp_path / "calib.txt"
        path.write_text("cam0=[1 0 2; 0 1 3; 0 0 1]\n")
        with pytest.raises(DataFormatError, match="no 'baseline=' line"):
            read_middlebury_calib(path)

    def test_doffs_defaults_to_the_principal_point_difference(self, tmp_path):
        path = tmp_path / "calib.txt"
        path.write_text("cam0=[500 0 30; 0 500 20; 0 0 1]\ncam1=[500 0 34.5; 0 500 20; 0 0 1]\nbaseline=150\n")
        assert read_middlebury_calib(path)["doffs"] == pytest.approx(4.5)


class TestReadCalibration:
    def test_reads_motorcycle_in_metres_with_its_image_size(self, samples):
        calib = read_calibration(samples / MOTORCYCLE)
        assert calib == Calibration(
            focal=999.421, baseline_m=0.193001, doffs=32.778, cx=294.182, cy=252.932, width=741, height=497
        )
        assert calib.source == str(samples / MOTORCYCLE)

    def test_recognises_middlebury_by_content_whatever_the_file_name(self, tmp_path):
        path = tmp_path / "cameras.cfg"
        path.write_text(SMALL_CALIB)
        calib = read_calibration(path)
        assert (calib.focal, calib.baseline_m, calib.doffs, calib.cx, calib.cy) == (500, 0.15, 4, 30, 20)
        assert (calib.width, calib.height) == (70, 40)

    def test_without_a_size_the_calibration_fits_any_image(self, tmp_path):
        path = tmp_path / "calib.txt"
        path.write_text("cam0=[500 0 30; 0 500 20; 0 0 1]\nbaseline=150\nwidth=70\n")  # no height
        calib = read_calibration(path)
        assert calib.width is None and calib.height is None and calib.doffs == 0.0

    def test_a_broken_middlebury_file_raises_the_readers_error(self, tmp_path):
        path = tmp_path / "calib.txt"
        path.write_text("cam0=[1 0 2; 0 1]\nbaseline=100\n")
        with pytest.raises(DataFormatError, match="cam0 must be a 3x3 matrix"):
            read_calibration(path)

    def test_raises_naming_the_file_of_an_unknown_format(self, tmp_path):
        path = tmp_path / "calib.json"
        path.write_text('{"fx": 500, "baseline": 0.1}\n')
        known = r"calib.json is not a calibration file of a known format \(middlebury"
        with pytest.raises(DataFormatError, match=known):
            read_calibration(path)

    def test_raises_for_an_unknown_format_name(self, tmp_path):
        path = tmp_path / "calib.txt"
        path.write_text(SMALL_CALIB)
        with pytest.raises(ValueError, match=r"format must be one of \('middlebury', .*\) or None, got 'zed'"):
            read_calibration(path, format="zed")

    def test_format_given_reads_without_recognising(self, tmp_path):
        path = tmp_path / "calib.txt"
        path.write_text("# nothing but a comment\n")
        with pytest.raises(DataFormatError, match="no 'cam0=' line"):
            read_calibration(path, format="middlebury")

    def test_missing_file_raises_naming_it(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="read_calibration: no such file: .*nope.txt"):
            read_calibration(tmp_path / "nope.txt")

    def test_every_format_has_a_name_description_recogniser_and_reader(self):
        for name, entry in CALIBRATION_FORMATS.items():
            assert entry.name == name and entry.description
            assert callable(entry.recognises) and callable(entry.read)


class TestCalibration:
    @pytest.mark.parametrize(
        "kwargs, error, match",
        [
            ({"focal": 0.0}, ValueError, "focal must be > 0, got 0.0"),
            ({"baseline_m": -0.1}, ValueError, "baseline_m must be > 0, got -0.1"),
            ({"focal": math.nan}, ValueError, "focal must be finite, got nan"),
            ({"doffs": math.inf}, ValueError, "doffs must be finite, got inf"),
            ({"focal": "500"}, TypeError, "focal must be a number, got str"),
            ({"cx": True}, TypeError, "cx must be a number, got bool"),
            ({"width": 70}, ValueError, "width and height go together"),
            ({"width": 0, "height": 40}, ValueError, "width must be a positive int or None, got 0"),
            ({"width": 70.0, "height": 40}, ValueError, "width must be a positive int or None, got 70.0"),
        ],
    )
    def test_rejects_bad_values_naming_them(self, kwargs, error, match):
        with pytest.raises(error, match=match):
            Calibration(**{"focal": 500.0, "baseline_m": 0.1, **kwargs})

    def test_for_size_puts_a_missing_principal_point_at_the_image_centre(self):
        resolved = Calibration(focal=500.0, baseline_m=0.1).for_size(40, 70)
        assert (resolved.cx, resolved.cy) == (34.5, 19.5)
        given = Calibration(focal=500.0, baseline_m=0.1, cx=3.0).for_size(40, 70)
        assert (given.cx, given.cy) == (3.0, 19.5)

    def test_for_size_rejects_a_calibration_of_another_resolution(self):
        calib = Calibration(focal=500.0, baseline_m=0.1, width=70, height=40, source="calib.txt")
        assert calib.for_size(40, 70).focal == 500.0
        message = r"calib.txt is for 70 x 40 images, got 70 x 41 \(a calibration of another resolution\)"
        with pytest.raises(ValueError, match=message):
            calib.for_size(41, 70)

    def test_depth_is_baseline_times_focal_over_disparity_plus_doffs(self):
        calib = Calibration(focal=10.0, baseline_m=0.5, doffs=2.0)
        depth = calib.depth(np.array([[2.0, 0.0, -1.0, -1.5, -2.0, -4.0, np.nan]], dtype=np.float32))
        assert depth.dtype == np.float32
        # d + doffs = 4, 2, 1 -> 5 / (d + doffs); 0.5 is below MIN_DISPARITY_PX, 0 and -2 at or
        # beyond infinity: all NaN, as is the unknown disparity.
        np.testing.assert_array_equal(depth[0], [1.25, 2.5, 5.0, np.nan, np.nan, np.nan, np.nan])

    def test_depth_checks_the_image_size(self):
        calib = Calibration(focal=10.0, baseline_m=0.5, width=3, height=2)
        with pytest.raises(ValueError, match="is for 3 x 2 images, got 4 x 2"):
            calib.depth(np.ones((2, 4)))

    def test_point_cloud_back_projects_in_metres_with_the_images_colours(self):
        calib = Calibration(focal=10.0, baseline_m=0.5, cx=1.0, cy=0.0)
        disparity = np.array([[5.0, 0.0, 5.0], [10.0, 5.0, 5.0]], dtype=np.float32)
        image = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
        points, colors = calib.point_cloud(disparity, image)
        # z = 0.5 * 10 / d; x = (u - 1) z / 10; y = v z / 10; the zero disparity is skipped.
        expected = [[-0.1, 0.0, 1.0], [0.1, 0.0, 1.0], [-0.05, 0.05, 0.5], [0.0, 0.1, 1.0], [0.1, 0.1, 1.0]]
        np.testing.assert_allclose(points, expected, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(colors, image.reshape(-1, 3)[[0, 2, 3, 4, 5]])

    def test_point_cloud_without_an_image_has_no_colours(self):
        points, colors = Calibration(focal=10.0, baseline_m=0.5).point_cloud(np.ones((2, 2)))
        assert points.shape == (4, 3) and colors is None


class TestDepthFromDisparity:
    def test_is_inf_at_or_beyond_infinity_and_nan_where_unknown(self):
        depth = depth_from_disparity(np.array([[2.0, 0.0, -1.0, np.nan]]), focal=10.0, baseline=0.5)
        np.testing.assert_array_equal(depth[0, :3], [2.5, np.inf, np.inf])
        assert np.isnan(depth[0, 3])

    @pytest.mark.parametrize("name", ["focal", "baseline"])
    def test_raises_on_a_non_positive_focal_or_baseline(self, name):
        kwargs = {"focal": 10.0, "baseline": 1.0, name: 0.0}
        with pytest.raises(ValueError, match=f"depth_from_disparity: {name} must be a positive number"):
            depth_from_disparity(np.ones((2, 2)), **kwargs)

    def test_raises_on_a_disparity_that_is_not_h_w(self):
        with pytest.raises(ValueError, match=r"disp must be a non-empty \(H, W\) array, got shape \(1, 2, 2\)"):
            depth_from_disparity(np.ones((1, 2, 2)), focal=10.0, baseline=1.0)


def test_point_cloud_from_depth_skips_pixels_without_a_finite_positive_depth():
    depth = np.array([[1.0, np.inf, 0.0, -1.0, np.nan, 2.0]], dtype=np.float32)
    points, colors = point_cloud_from_depth(depth, focal=1.0, cx=0.0, cy=0.0)
    np.testing.assert_array_equal(points, [[0.0, 0.0, 1.0], [10.0, 0.0, 2.0]])
    assert colors is None


# KITTI 2015's published rectified projections (training/calib_cam_to_cam, a 2011_09_26 drive).
P_RECT_02 = "7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03"
P_RECT_03 = "7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.728540e+02 2.199936e+00 0 0 1 2.729905e-03"
KITTI_CAM_TO_CAM = (
    "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\nS_00: 1.392000e+03 5.120000e+02\n"
    f"S_rect_02: 1.242000e+03 3.750000e+02\nP_rect_02: {P_RECT_02}\n"
    f"S_rect_03: 1.242000e+03 3.750000e+02\nP_rect_03: {P_RECT_03}\n"
)


def _stereo_rectify(baseline: float = 0.12, size: tuple[int, int] = (640, 480)):
    """Q, P1, P2 from cv2.stereoRectify for two identical cameras side by side."""
    import cv2

    camera = np.array([[600.0, 0, 330], [0, 600.0, 235], [0, 0, 1]])
    rotation = cv2.Rodrigues(np.array([0.0, 0.01, 0.0]))[0]
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(
        camera, np.zeros(5), camera, np.zeros(5), size, rotation, np.array([[-baseline], [0.0], [0.0]]), alpha=0
    )
    return q, p1, p2


class TestOtherFormats:
    def test_the_stereodemo_json(self, tmp_path):
        path = tmp_path / "stereodemo_calibration.json"
        path.write_text(
            '{"width": 640, "height": 480, "baseline_meters": 0.075, "fx": 451.03, "fy": 451.03, '
            '"cx0": 299.04, "cx1": 301.04, "cy": 255.17, "depth_range": [1.0, 5.0]}'
        )
        calib = read_calibration(path)
        assert (calib.focal, calib.baseline_m, calib.cx, calib.cy) == (451.03, 0.075, 299.04, 255.17)
        assert calib.doffs == pytest.approx(2.0) and (calib.width, calib.height) == (640, 480)
        assert calib.depth_range == (1.0, 5.0)
        # depth = f B / (d + doffs)
        assert calib.depth(np.full((480, 640), 20.0))[0, 0] == pytest.approx(451.03 * 0.075 / 22.0, rel=1e-6)

    @pytest.mark.parametrize("suffix", [".yml", ".xml"])
    @pytest.mark.parametrize("keys", [("Q",), ("P1", "P2")])
    def test_opencv_filestorage_matches_reproject_image_to_3d(self, tmp_path, suffix, keys):
        import cv2

        q, p1, p2 = _stereo_rectify()
        path = tmp_path / f"stereo{suffix}"
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        for key, value in (("Q", q), ("P1", p1), ("P2", p2)):
            if key in keys:
                storage.write(key, value)
        storage.write("width", 640)
        storage.write("height", 480)
        storage.release()
        calib = read_calibration(path)
        assert calib.baseline_m == pytest.approx(0.12, rel=1e-6)
        assert (calib.width, calib.height) == (640, 480)
        disparity = np.random.default_rng(0).uniform(5, 60, (480, 640)).astype(np.float32)
        expected = cv2.reprojectImageTo3D(disparity, q)[..., 2]  # OpenCV's own depth from Q
        np.testing.assert_allclose(calib.depth(disparity), expected, rtol=1e-4)

    def test_an_opencv_baseline_in_millimetres_warns(self, tmp_path):
        import cv2

        q, _, _ = _stereo_rectify(baseline=120.0)
        path = tmp_path / "stereo.yml"
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        storage.write("Q", q)
        storage.release()
        with pytest.warns(UserWarning, match="baseline 120 read as metres"):
            read_calibration(path)

    def test_an_opencv_file_without_q_or_p1_p2(self, tmp_path):
        import cv2

        path = tmp_path / "camera.yml"
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        storage.write("K", np.eye(3))
        storage.release()
        with pytest.raises(DataFormatError, match="neither a 4x4 Q nor 3x4 P1 and P2"):
            read_calibration(path)

    def test_kitti_calib_cam_to_cam(self, tmp_path):
        path = tmp_path / "calib_cam_to_cam.txt"
        path.write_text(KITTI_CAM_TO_CAM)
        calib = read_calibration(path)
        assert calib.focal == pytest.approx(721.5377)
        # cameras 2 and 3 are 0.532 m apart: (44.857 + 339.524) / 721.54
        assert calib.baseline_m == pytest.approx((44.85728 + 339.5242) / 721.5377)
        assert (calib.width, calib.height, calib.doffs) == (1242, 375, 0.0)

    @pytest.mark.parametrize(
        "name, text, match",
        [
            ("c.json", '{"fx": 451, "baseline_meters": 0.075', "not valid JSON"),
            ("c.json", '{"fx": "a", "cx0": 1, "cy": 1, "baseline_meters": 0.075}', "fx must be numbers"),
            ("c.json", '{"baseline_meters": 0.075}', "has no fx, cx0, cy"),
            ("k.txt", "calib_time: x\nP_rect_02: 1 2 3\n", "no 3x4 P_rect_02"),
            ("k.txt", "calib_time: x\nP_rect_02: a b\n", "P_rect_02 must hold numbers"),
        ],
    )
    def test_broken_files_name_themselves(self, tmp_path, name, text, match):
        path = tmp_path / name
        path.write_text(text)
        with pytest.raises(DataFormatError, match=match):
            read_calibration(path)

    @pytest.mark.parametrize("seed", range(5))
    def test_random_bytes_are_a_clear_error(self, tmp_path, seed):
        path = tmp_path / "calib.bin"
        path.write_bytes(np.random.default_rng(seed).integers(0, 256, 300, dtype=np.uint8).tobytes())
        with pytest.raises(DataFormatError, match="calib.bin"):
            read_calibration(path)


def test_a_calibration_value_out_of_range_names_the_file(tmp_path):
    path = tmp_path / "calib.json"
    path.write_text('{"fx": 451, "cx0": 1, "cy": 1, "baseline_meters": -0.075}')
    with pytest.raises(DataFormatError, match=r"calib.json \(stereodemo\): Calibration: baseline_m must be > 0"):
        read_calibration(path)


class TestDepthRange:
    # focal x baseline = 5 m px: depth 5 / (d + doffs); MIN_DISPARITY_PX = 1 -> at most 5 m.
    CALIB = Calibration(focal=10.0, baseline_m=0.5)
    DISP = np.array([[0.5, 1.0, 2.0, 2.5, 5.0, 10.0, np.nan, 0.0]], dtype=np.float32)

    def test_keeps_only_the_depths_inside_the_range(self):
        depth = self.CALIB.depth(self.DISP, depth_range=(1.0, 2.5))
        # depths 10, 5, 2.5, 2, 1, 0.5: kept 2.5, 2 and 1 (both ends included)
        np.testing.assert_array_equal(depth[0], [np.nan, np.nan, 2.5, 2.0, 1.0, np.nan, np.nan, np.nan])

    def test_without_a_range_no_depth_beyond_one_pixel_of_disparity(self):
        assert MIN_DISPARITY_PX == 1.0
        assert self.CALIB.depth_limits() == (0.0, 5.0)
        depth = self.CALIB.depth(self.DISP)
        np.testing.assert_array_equal(depth[0], [np.nan, 5.0, 2.5, 2.0, 1.0, 0.5, np.nan, np.nan])
        # the floor holds under a wider range too
        assert self.CALIB.depth_limits((0.0, math.inf)) == (0.0, 5.0)

    def test_the_calibrations_range_applies_unless_an_argument_replaces_it(self):
        calib = Calibration(focal=10.0, baseline_m=0.5, depth_range=(2.0, 3.0))
        assert calib.depth_limits() == (2.0, 3.0)
        assert np.isfinite(calib.depth(self.DISP)).sum() == 2  # 2.5 and 2
        assert calib.depth_limits((0.4, 1.5)) == (0.4, 1.5)
        np.testing.assert_array_equal(np.nonzero(np.isfinite(calib.depth(self.DISP, (0.4, 1.5))))[1], [4, 5])

    def test_the_point_cloud_holds_the_pixels_the_depth_keeps(self):
        calib = Calibration(focal=10.0, baseline_m=0.5, cx=0.0, cy=0.0, depth_range=(1.0, 2.5))
        points, _ = calib.point_cloud(self.DISP)
        np.testing.assert_allclose(points[:, 2], [2.5, 2.0, 1.0])
        np.testing.assert_allclose(points[:, 0], [2 * 2.5 / 10, 3 * 2.0 / 10, 4 * 1.0 / 10])  # x = u z / f

    @pytest.mark.parametrize(
        "depth_range, error, message",
        [
            ((5.0, 1.0), ValueError, r"0 <= near < far, got \(5, 1\)"),
            ((-1.0, 2.0), ValueError, "0 <= near < far"),
            ((1.0, math.nan), ValueError, "0 <= near < far"),
            ((1.0,), TypeError, r"must be \(near, far\) in metres or None"),
            ("1 5", TypeError, r"must be \(near, far\) in metres or None"),
            ((1.0, "5"), TypeError, "two numbers"),
        ],
    )
    def test_a_bad_range_is_refused_naming_it(self, depth_range, error, message):
        with pytest.raises(error, match=f"Calibration: depth_range .*{message}"):
            Calibration(focal=10.0, baseline_m=0.5, depth_range=depth_range)
        with pytest.raises(error, match=f"Calibration.depth_limits: depth_range .*{message}"):
            self.CALIB.depth(self.DISP, depth_range)

    def test_a_stereodemo_json_with_a_bad_range_names_the_file(self, tmp_path):
        path = tmp_path / "stereodemo_calibration.json"
        path.write_text('{"baseline_meters": 0.075, "fx": 451.0, "cx0": 299.0, "cy": 255.0, "depth_range": [5, 1]}')
        with pytest.raises(DataFormatError, match=r"stereodemo_calibration.json \(stereodemo\): .*depth_range"):
            read_calibration(path)

    def test_the_oakd_calibration_keeps_its_depth_range(self, oakd_dir):
        calib = read_calibration(oakd_dir / "stereodemo_calibration.json")
        assert calib.depth_range == (1.0, 5.0)
        assert calib.depth_limits() == (1.0, 5.0)  # 5 m is nearer than 1 px (f B = 33.8 m px)
        far = calib.focal * calib.baseline_m
        assert replace(calib, depth_range=None).depth_limits() == (0.0, pytest.approx(far))
