"""Readers and writers of ltnet.data.formats: real sample files where we have them (SceneFlow PFM,
Middlebury 2014), small files written in the exact format otherwise."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from ltnet.data.formats import (
    DataFormatError,
    read_disparity,
    read_eth3d_disparity,
    read_image,
    read_kitti_disparity,
    read_mask_png,
    read_middlebury_disparity,
    read_pfm,
    read_spring_disparity,
    read_usvinland_disparity,
    write_kitti_disparity,
    write_pfm,
    write_spring_disparity,
    write_usvinland_disparity,
)
from ltnet.io.calibration import read_middlebury_calib

SCENEFLOW_FRAME = "A-0032-0006"


def _pfm_bytes(array: np.ndarray, magic: bytes, scale: float, header_sep: bytes = b"\n") -> bytes:
    """A PFM file written by hand (independent of write_pfm)."""
    height, width = array.shape[:2]
    dtype = "<f4" if scale < 0 else ">f4"
    header = magic + header_sep + f"{width} {height}".encode() + header_sep + repr(scale).encode() + b"\n"
    return header + np.ascontiguousarray(array[::-1], dtype=dtype).tobytes()


class TestReadPfm:
    def test_reads_sceneflow_sample_as_top_down_float32(self, samples):
        disp = read_pfm(samples / "sceneflow" / "disparity" / "left" / f"{SCENEFLOW_FRAME}.pfm")
        assert disp.shape == (540, 960) and disp.dtype == np.float32
        assert np.isfinite(disp).all()
        assert 0 < disp.min() and disp.max() < 400
        # Rows are flipped to top-down: the image's lowest rows hold the nearest surfaces in
        # this frame (the floor of the scene, larger disparity than the top rows).
        assert disp[-20:].mean() > disp[:20].mean()

    @pytest.mark.parametrize("scale", [-1.0, 1.0, -0.00392, 2.5], ids=["le", "be", "le-small", "be-large"])
    def test_reads_both_byte_orders_and_keeps_values_unscaled(self, tmp_path, scale):
        array = np.arange(12, dtype=np.float32).reshape(3, 4) * 1.5
        path = tmp_path / "x.pfm"
        path.write_bytes(_pfm_bytes(array, b"Pf", scale))
        np.testing.assert_array_equal(read_pfm(path), array)

    def test_reads_colour_pfm(self, tmp_path):
        array = np.random.default_rng(0).random((5, 7, 3), dtype=np.float32)
        path = tmp_path / "c.pfm"
        path.write_bytes(_pfm_bytes(array, b"PF", -1.0))
        np.testing.assert_array_equal(read_pfm(path), array)

    def test_accepts_header_with_trailing_spaces(self, tmp_path):
        # The SceneFlow files write "Pf \n960 540 \n-1.0\n".
        array = np.ones((2, 3), np.float32)
        path = tmp_path / "s.pfm"
        path.write_bytes(b"Pf \n3 2 \n-1.0\n" + array.astype("<f4").tobytes())
        np.testing.assert_array_equal(read_pfm(path), array)

    def test_raises_naming_the_file_when_missing(self, tmp_path):
        path = tmp_path / "missing.pfm"
        with pytest.raises(FileNotFoundError, match="missing.pfm"):
            read_pfm(path)

    def test_raises_naming_the_file_when_truncated(self, tmp_path):
        path = tmp_path / "short.pfm"
        path.write_bytes(_pfm_bytes(np.ones((4, 4), np.float32), b"Pf", -1.0)[:-8])
        with pytest.raises(DataFormatError, match="short.pfm.*truncated"):
            read_pfm(path)

    def test_raises_naming_the_file_when_not_pfm(self, tmp_path):
        path = tmp_path / "image.pfm"
        cv2.imwrite(str(tmp_path / "image.png"), np.zeros((4, 4), np.uint8))
        path.write_bytes((tmp_path / "image.png").read_bytes())
        with pytest.raises(DataFormatError, match="image.pfm is not a PFM file"):
            read_pfm(path)


class TestWritePfm:
    @pytest.mark.parametrize("shape", [(6, 9), (6, 9, 3)], ids=["grey", "colour"])
    def test_round_trips_through_read_pfm(self, tmp_path, shape):
        array = np.random.default_rng(1).normal(size=shape).astype(np.float32)
        array[0, 0] = np.inf
        write_pfm(tmp_path / "a.pfm", array)
        np.testing.assert_array_equal(read_pfm(tmp_path / "a.pfm"), array)

    def test_accepts_a_1_h_w_tensor(self, tmp_path):
        tensor = torch.arange(6, dtype=torch.float64).reshape(1, 2, 3)
        write_pfm(tmp_path / "t.pfm", tensor)
        np.testing.assert_array_equal(read_pfm(tmp_path / "t.pfm"), tensor[0].numpy().astype(np.float32))

    def test_writes_little_endian_header(self, tmp_path):
        write_pfm(tmp_path / "h.pfm", np.zeros((2, 3), np.float32))
        assert (tmp_path / "h.pfm").read_bytes().startswith(b"Pf\n3 2\n-1.0\n")

    @pytest.mark.parametrize("shape", [(2, 3, 2), (4,), (0, 3)])
    def test_raises_on_bad_shape(self, tmp_path, shape):
        with pytest.raises(ValueError, match="write_pfm: array must be"):
            write_pfm(tmp_path / "bad.pfm", np.zeros(shape, np.float32))

    def test_raises_on_non_positive_scale(self, tmp_path):
        with pytest.raises(ValueError, match="scale must be > 0"):
            write_pfm(tmp_path / "bad.pfm", np.zeros((2, 2)), scale=-1)


class TestMiddlebury:
    def test_reads_motorcycle_disparity_with_inf_as_invalid(self, samples):
        folder = samples / "middlebury2014" / "trainingQ" / "Motorcycle"
        disp, valid = read_middlebury_disparity(folder / "disp0GT.pfm")
        raw = read_pfm(folder / "disp0GT.pfm")
        assert disp.shape == (497, 741) and valid.dtype == bool
        np.testing.assert_array_equal(valid, np.isfinite(raw))
        assert 0.9 < valid.mean() < 1.0  # the quarter-size GT has a few unknown pixels
        assert (disp[~valid] == 0).all()
        calib = read_middlebury_calib(folder / "calib.txt")
        # calib.txt's vmin / vmax bound the ground truth.
        assert calib["vmin"] - 1 <= disp[valid].min() and disp[valid].max() <= calib["vmax"] + 1

    def test_reads_nocc_mask_values(self, samples):
        mask = read_mask_png(samples / "middlebury2014" / "trainingQ" / "Motorcycle" / "mask0nocc.png")
        assert mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 128, 255}


class TestKitti:
    def test_divides_by_256_and_marks_zero_invalid(self, tmp_path):
        raw = np.array([[0, 256, 2688], [65535, 1, 0]], np.uint16)
        cv2.imwrite(str(tmp_path / "d.png"), raw)
        disp, valid = read_kitti_disparity(tmp_path / "d.png")
        np.testing.assert_allclose(disp, raw / 256.0)
        np.testing.assert_array_equal(valid, raw > 0)

    def test_write_round_trips(self, tmp_path):
        disp = np.array([[0.0, 1.5, 10.25], [200.0, 3.0, 0.0]], np.float32)
        valid = np.array([[False, True, True], [True, False, True]])
        write_kitti_disparity(tmp_path / "w.png", disp, valid)
        back, back_valid = read_kitti_disparity(tmp_path / "w.png")
        np.testing.assert_allclose(back[back_valid], disp[valid & (disp > 0)])
        np.testing.assert_array_equal(back_valid, valid & (disp > 0))

    def test_raises_naming_the_file_on_8_bit_png(self, tmp_path):
        cv2.imwrite(str(tmp_path / "eight.png"), np.ones((3, 3), np.uint8))
        with pytest.raises(DataFormatError, match="eight.png: expected a single-channel uint16"):
            read_kitti_disparity(tmp_path / "eight.png")

    def test_raises_naming_the_file_when_corrupt(self, tmp_path):
        (tmp_path / "broken.png").write_bytes(b"\x89PNG\r\n\x1a\nnot really")
        with pytest.raises(DataFormatError, match="broken.png"):
            read_kitti_disparity(tmp_path / "broken.png")


class TestUsvInland:
    def test_scales_value_by_50_over_255_and_marks_zero_invalid(self, tmp_path):
        raw = np.array([[0, 255, 51], [102, 5, 0]], np.uint8)
        cv2.imwrite(str(tmp_path / "d.png"), raw)
        disp, valid = read_usvinland_disparity(tmp_path / "d.png")
        np.testing.assert_allclose(disp, raw / 255.0 * 50.0, rtol=1e-6)
        np.testing.assert_array_equal(valid, raw > 0)

    def test_write_round_trips_to_quantisation(self, tmp_path):
        disp = np.array([[0.0, 50.0, 12.3]], np.float32)
        write_usvinland_disparity(tmp_path / "w.png", disp)
        back, _ = read_usvinland_disparity(tmp_path / "w.png")
        np.testing.assert_allclose(back, disp, atol=50 / 255 / 2 + 1e-6)


class TestSpring:
    def test_reads_every_second_value_with_nan_invalid(self, tmp_path):
        full = np.arange(48, dtype=np.float32).reshape(6, 8)
        full[0, 2] = np.nan
        write_spring_disparity(tmp_path / "d.dsp5", full)
        disp, valid = read_spring_disparity(tmp_path / "d.dsp5")
        assert disp.shape == (3, 4)
        expected = full[::2, ::2]
        np.testing.assert_array_equal(valid, np.isfinite(expected))
        np.testing.assert_array_equal(disp[valid], expected[valid])
        assert disp[0, 1] == 0 and not valid[0, 1]

    def test_reads_full_resolution_without_subsampling(self, tmp_path):
        write_spring_disparity(tmp_path / "d.dsp5", np.ones((4, 6), np.float32))
        disp, _ = read_spring_disparity(tmp_path / "d.dsp5", subsample=False)
        assert disp.shape == (4, 6)

    def test_raises_naming_the_file_without_disparity_key(self, tmp_path):
        h5py = pytest.importorskip("h5py")
        with h5py.File(tmp_path / "other.dsp5", "w") as file:
            file.create_dataset("flow", data=np.zeros((2, 2)))
        with pytest.raises(DataFormatError, match="other.dsp5 has no dataset 'disparity'"):
            read_spring_disparity(tmp_path / "other.dsp5")

    def test_raises_naming_the_file_when_not_hdf5(self, tmp_path):
        pytest.importorskip("h5py")
        (tmp_path / "text.dsp5").write_text("not hdf5")
        with pytest.raises(DataFormatError, match="text.dsp5"):
            read_spring_disparity(tmp_path / "text.dsp5")


class TestEth3d:
    def test_reads_pfm_with_inf_invalid(self, tmp_path):
        array = np.array([[1.0, np.inf], [2.5, 3.0]], np.float32)
        write_pfm(tmp_path / "disp0GT.pfm", array)
        disp, valid = read_eth3d_disparity(tmp_path / "disp0GT.pfm")
        np.testing.assert_array_equal(valid, [[True, False], [True, True]])
        np.testing.assert_array_equal(disp, [[1.0, 0.0], [2.5, 3.0]])


class TestReadImage:
    def test_drops_alpha_of_the_sceneflow_rgba_png(self, samples):
        path = samples / "sceneflow" / "RGB_cleanpass" / "left" / f"{SCENEFLOW_FRAME}.png"
        image = read_image(path)
        assert image.shape == (540, 960, 3) and image.dtype == np.float32
        assert 0.0 <= image.min() and image.max() <= 1.0
        bgra = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        np.testing.assert_allclose(image[..., 0], bgra[..., 2] / 255.0, atol=1e-7)

    def test_returns_rgb_order(self, tmp_path):
        bgr = np.zeros((2, 2, 3), np.uint8)
        bgr[..., 2] = 255  # red in OpenCV's BGR order
        cv2.imwrite(str(tmp_path / "red.png"), bgr)
        image = read_image(tmp_path / "red.png")
        np.testing.assert_array_equal(image[0, 0], [1.0, 0.0, 0.0])

    def test_repeats_grey_and_scales_16_bit(self, tmp_path):
        cv2.imwrite(str(tmp_path / "grey16.png"), np.full((3, 4), 65535, np.uint16))
        image = read_image(tmp_path / "grey16.png")
        assert image.shape == (3, 4, 3)
        np.testing.assert_allclose(image, 1.0)

    def test_raises_naming_the_file_when_missing_or_corrupt(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="nope.png"):
            read_image(tmp_path / "nope.png")
        (tmp_path / "bad.jpg").write_bytes(b"garbage")
        with pytest.raises(DataFormatError, match="bad.jpg"):
            read_image(tmp_path / "bad.jpg")


class TestReadDisparity:
    def test_picks_the_reader_by_suffix(self, tmp_path):
        write_pfm(tmp_path / "a.pfm", np.array([[1.0, np.nan]], np.float32))
        cv2.imwrite(str(tmp_path / "b.png"), np.array([[512, 0]], np.uint16))
        cv2.imwrite(str(tmp_path / "c.png"), np.array([[7, 0]], np.uint8))
        np.save(tmp_path / "d.npy", np.array([[2.0, np.inf]], np.float32))
        for name, value in (("a.pfm", 1.0), ("b.png", 2.0), ("c.png", 7.0), ("d.npy", 2.0)):
            disp, valid = read_disparity(tmp_path / name)
            np.testing.assert_array_equal(valid, [[True, False]], err_msg=name)
            assert disp[0, 0] == value and disp[0, 1] == 0, name

    def test_png_scale_overrides_the_default(self, tmp_path):
        cv2.imwrite(str(tmp_path / "u.png"), np.array([[255]], np.uint8))
        disp, _ = read_disparity(tmp_path / "u.png", png_scale=50 / 255)
        assert disp[0, 0] == pytest.approx(50.0)

    def test_raises_on_unknown_suffix(self, tmp_path):
        (tmp_path / "d.exr").write_bytes(b"")
        with pytest.raises(DataFormatError, match=r"d.exr: unknown disparity format '.exr'"):
            read_disparity(tmp_path / "d.exr")
