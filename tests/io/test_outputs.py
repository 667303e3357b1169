"""ltnet.io.outputs: every output kind written and read back; the checks before anything is written."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ltnet.data.formats import read_kitti_disparity, read_pfm
from ltnet.io.calibration import Calibration
from ltnet.io.outputs import (
    OUTPUT_KINDS,
    check_outputs,
    output_paths,
    write_depth,
    write_npy,
    write_outputs,
    write_point_cloud,
)
from ltnet.visualize import colorize_disparity

H, W = 6, 8
CALIB = Calibration(focal=50.0, baseline_m=0.2, doffs=1.0, cx=3.0, cy=2.0)


def disparity() -> np.ndarray:
    """(H, W) float32 with fractions, zeros (at infinity only with doffs 0) and a large value."""
    disp = np.tile(np.linspace(0.0, 20.0, W, dtype=np.float32), (H, 1))
    disp[0, 0] = 300.0  # beyond the 16-bit PNG's 256 px: saturates there
    return disp


def image() -> np.ndarray:
    return np.random.default_rng(0).random((H, W, 3), dtype=np.float32)


def read_ply(path):
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    return raw[:end].decode("ascii").splitlines(), raw[end:]


PLY_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])


class TestWriteOutputs:
    def test_writes_every_kind_under_its_derived_name(self, tmp_path):
        confidence = np.full(disparity().shape, 0.5, np.float32)
        files = write_outputs(
            disparity(),
            tmp_path / "out" / "pair",
            tuple(OUTPUT_KINDS),
            calibration=CALIB,
            image=image(),
            confidence=confidence,
        )
        assert {kind: path.name for kind, path in files.items()} == {
            "png": "pair.png",
            "npy": "pair.npy",
            "pfm": "pair.pfm",
            "png16": "pair_disp16.png",
            "depth": "pair_depth.npy",
            "ply": "pair.ply",
            "confidence": "pair_confidence.png",
            "confidence_npy": "pair_confidence.npy",
        }
        assert sorted(p.name for p in (tmp_path / "out").iterdir()) == sorted(p.name for p in files.values())

    def test_each_kind_reads_back(self, tmp_path):
        disp, rgb = disparity(), image()
        kinds = tuple(k for k in OUTPUT_KINDS if not k.startswith("confidence"))  # tests/test_confidence.py
        files = write_outputs(disp, tmp_path / "p", kinds, calibration=CALIB, image=rgb)
        colour = cv2.cvtColor(cv2.imread(str(files["png"]), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(colour, colorize_disparity(disp))
        np.testing.assert_array_equal(np.load(files["npy"]), disp)
        np.testing.assert_array_equal(read_pfm(files["pfm"]), disp)
        png16, valid = read_kitti_disparity(files["png16"])
        expected16 = np.minimum(np.round(disp * 256), 65535) / 256
        np.testing.assert_array_equal(png16, expected16.astype(np.float32))
        assert not valid[0, 1] or disp[0, 1] > 0  # 0 px is KITTI's "no value"
        depth = np.load(files["depth"])
        np.testing.assert_allclose(depth, 0.2 * 50.0 / (disp + 1.0), rtol=1e-6)
        header, body = read_ply(files["ply"])
        assert header[1] == "format binary_little_endian 1.0" and f"element vertex {H * W}" in header
        vertices = np.frombuffer(body, dtype=PLY_VERTEX)
        np.testing.assert_allclose(vertices["z"], depth.reshape(-1), rtol=1e-6)
        # The pixel (v=0, u=0): x = (0 - cx) z / f, y = (0 - cy) z / f.
        z = depth[0, 0]
        np.testing.assert_allclose([vertices["x"][0], vertices["y"][0]], [-3 * z / 50, -2 * z / 50], rtol=1e-5)
        np.testing.assert_array_equal(vertices["r"].reshape(H, W), np.round(rgb[..., 0] * 255).astype(np.uint8))

    def test_explicit_paths_win_and_depth_goes_to_pfm_by_suffix(self, tmp_path):
        paths = {"png": tmp_path / "colour.jpg", "depth": tmp_path / "d" / "depth.pfm"}
        files = write_outputs(disparity(), tmp_path / "p", ("png", "npy", "depth"), calibration=CALIB, paths=paths)
        assert files == {"png": paths["png"], "npy": tmp_path / "p.npy", "depth": paths["depth"]}
        assert cv2.imread(str(paths["png"])).shape == (H, W, 3)
        np.testing.assert_allclose(read_pfm(paths["depth"]), CALIB.depth(disparity()))

    def test_default_is_the_colour_png_alone(self, tmp_path):
        assert write_outputs(disparity(), tmp_path / "p") == {"png": tmp_path / "p.png"}
        assert [p.name for p in tmp_path.iterdir()] == ["p.png"]

    def test_one_kind_may_be_given_as_a_string(self, tmp_path):
        assert write_outputs(disparity(), tmp_path / "p", "npy") == {"npy": tmp_path / "p.npy"}

    def test_vmax_sets_the_colour_scale(self, tmp_path):
        disp = disparity()
        files = write_outputs(disp, tmp_path / "p", vmax=5.0)
        colour = cv2.cvtColor(cv2.imread(str(files["png"])), cv2.COLOR_BGR2RGB)
        np.testing.assert_array_equal(colour, colorize_disparity(disp, vmax=5.0))

    def test_ascii_ply(self, tmp_path):
        files = write_outputs(disparity(), tmp_path / "p", ("ply",), calibration=CALIB, ply_binary=False)
        header, body = read_ply(files["ply"])
        assert header[1] == "format ascii 1.0"
        rows = np.loadtxt(body.decode().splitlines())
        assert rows.shape == (H * W, 3)  # no image: no colour columns

    def test_principal_point_defaults_to_the_image_centre(self, tmp_path):
        calib = Calibration(focal=50.0, baseline_m=0.2, doffs=1.0)
        files = write_outputs(disparity(), tmp_path / "p", ("ply",), calibration=calib, ply_binary=False)
        rows = np.loadtxt(read_ply(files["ply"])[1].decode().splitlines())
        z = rows[0, 2]
        np.testing.assert_allclose(rows[0, :2], [-(W - 1) / 2 * z / 50, -(H - 1) / 2 * z / 50], rtol=1e-5)


class TestWriteOutputsChecksFirst:
    """Bad arguments raise before any file is written."""

    @pytest.mark.parametrize(
        "kwargs, error, match",
        [
            (
                {"kinds": ("png", "tiff")},
                ValueError,
                "unknown output kind 'tiff'; known: png, npy, pfm, png16, depth, ply",
            ),
            ({"kinds": ()}, ValueError, "no output kinds given"),
            ({"kinds": ("png", "ply")}, ValueError, "write_outputs: ply needs a calibration"),
            ({"kinds": ("depth", "ply")}, ValueError, "depth and ply need a calibration"),
            ({"kinds": ("depth",), "calibration": {"focal": 1}}, TypeError, "calibration must be a Calibration"),
            (
                {"kinds": ("png", "depth"), "calibration": CALIB, "paths": {"depth": "d.txt"}},
                ValueError,
                r"the depth file must end in .npy or .pfm, got d.txt",
            ),
            (
                {"kinds": ("png",), "paths": {"npy": "x.npy"}},
                ValueError,
                "paths gives a file for 'npy', which is not among",
            ),
            (
                {
                    "kinds": ("png", "depth"),
                    "calibration": Calibration(focal=1.0, baseline_m=1.0, width=W + 1, height=H),
                },
                ValueError,
                "is for 9 x 6 images, got 8 x 6",
            ),
            (
                {"kinds": ("png", "ply"), "calibration": CALIB, "depth_range": (3.0, 1.0)},
                ValueError,
                r"depth_range must be \(near, far\) metres with 0 <= near < far, got \(3, 1\)",
            ),
        ],
    )
    def test_raises_naming_the_problem_and_writes_nothing(self, tmp_path, kwargs, error, match):
        kinds = kwargs.pop("kinds")
        with pytest.raises(error, match=match):
            write_outputs(disparity(), tmp_path / "out" / "p", kinds, **kwargs)
        assert not (tmp_path / "out").exists()

    def test_raises_on_a_disparity_that_is_not_h_w(self, tmp_path):
        message = r"disparity must be a non-empty \(H, W\) array, got shape \(1, 6, 8\)"
        with pytest.raises(ValueError, match=message):
            write_outputs(disparity()[None], tmp_path / "p")
        assert not list(tmp_path.iterdir())


class TestOutputPaths:
    def test_adds_each_kinds_suffix_to_the_base(self, tmp_path):
        base = tmp_path / "x" / "frame.0001"  # a dot in the name is kept, not taken for a suffix
        assert output_paths(base, OUTPUT_KINDS) == {
            kind: tmp_path / "x" / ("frame.0001" + OUTPUT_KINDS[kind].suffix) for kind in OUTPUT_KINDS
        }

    def test_orders_kinds_as_the_table(self, tmp_path):
        assert list(output_paths(tmp_path / "p", ("ply", "png", "npy"))) == ["png", "npy", "ply"]


class TestCheckOutputs:
    def test_normalises_to_table_order_without_repeats(self):
        assert check_outputs(["npy", "png", "npy"]) == ("png", "npy")

    def test_names_the_caller(self):
        with pytest.raises(ValueError, match="predict_folder: unknown output kind 'jpg'"):
            check_outputs(("jpg",), fn="predict_folder")


class TestWriters:
    def test_write_npy_writes_at_exactly_the_path_given(self, tmp_path):
        write_npy(tmp_path / "disp.raw", disparity().astype(np.float64))
        assert [p.name for p in tmp_path.iterdir()] == ["disp.raw"]
        loaded = np.load(tmp_path / "disp.raw")
        assert loaded.dtype == np.float32
        np.testing.assert_array_equal(loaded, disparity())

    def test_write_depth_rejects_other_suffixes(self, tmp_path):
        with pytest.raises(ValueError, match="write_depth: the depth file must end in .npy or .pfm"):
            write_depth(tmp_path / "depth.png", disparity(), CALIB)
        assert not list(tmp_path.iterdir())

    @pytest.mark.parametrize("binary", [True, False])
    def test_a_point_cloud_without_points_is_a_valid_ply(self, tmp_path, binary):
        calib = Calibration(focal=50.0, baseline_m=0.2)  # doffs 0: zero disparity is at infinity
        write_point_cloud(tmp_path / "empty.ply", np.zeros((H, W)), calib, image(), binary=binary)
        header, body = read_ply(tmp_path / "empty.ply")
        assert "element vertex 0" in header and body.strip() == b""

    def test_write_point_cloud_without_image_has_no_colour_properties(self, tmp_path):
        write_point_cloud(tmp_path / "c.ply", disparity(), CALIB)
        header, _ = read_ply(tmp_path / "c.ply")
        assert [line.split()[-1] for line in header if line.startswith("property")] == ["x", "y", "z"]


class TestDepthRange:
    """depth and ply keep the depths inside the range (and above 1 px of disparity) and count the rest."""

    # f B = 10 m px; doffs 1: depth = 10 / (d + 1) for the ramp d = 0 .. 20 px (and 300 at one pixel)
    CALIB = Calibration(focal=50.0, baseline_m=0.2, doffs=1.0, cx=3.0, cy=2.0)

    def test_depth_and_ply_drop_the_same_pixels_and_count_them(self, tmp_path):
        disp = disparity()
        disp[1, 1] = np.nan  # unknown: not counted as left out
        depth_range = (1.0, 5.0)
        files = write_outputs(
            disp, tmp_path / "p", ("png", "depth", "ply"), calibration=self.CALIB, depth_range=depth_range
        )
        with np.errstate(divide="ignore"):
            expected = 10.0 / (disp.astype(np.float64) + 1.0)
        kept = np.isfinite(expected) & (expected >= 1.0) & (expected <= 5.0)
        depth = np.load(files["depth"])
        np.testing.assert_array_equal(np.isfinite(depth), kept)
        np.testing.assert_allclose(depth[kept], expected[kept], rtol=1e-6)
        header, body = read_ply(files["ply"])
        assert f"element vertex {kept.sum()}" in header
        z = np.frombuffer(body, dtype=np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4")]))["z"]
        assert z.min() >= 1.0 and z.max() <= 5.0
        assert files.depth_left_out == np.isfinite(disp).sum() - kept.sum() > 0
        assert files.depth_limits == (1.0, 5.0)

    def test_the_files_compare_as_the_dict_they_are(self, tmp_path):
        files = write_outputs(disparity(), tmp_path / "p", ("png", "npy"))
        assert files == {"png": tmp_path / "p.png", "npy": tmp_path / "p.npy"}
        assert files.depth_left_out is None and files.depth_limits is None  # neither depth nor ply

    def test_the_writers_return_what_they_left_out(self, tmp_path):
        disp = disparity()  # d + doffs >= 1 everywhere: nothing dropped without a range
        assert write_depth(tmp_path / "d.npy", disp, self.CALIB) == 0
        assert write_point_cloud(tmp_path / "c.ply", disp, self.CALIB) == 0
        # 10 / (d + 1) > 2 m for d < 4: the columns of 0 and 2.86 px, but for pixel (0, 0) (300 px)
        near = int((10.0 / (disp + 1.0) > 2.0).sum())
        assert near == 2 * H - 1
        assert write_depth(tmp_path / "d2.npy", disp, self.CALIB, depth_range=(0.0, 2.0)) == near
        assert write_point_cloud(tmp_path / "c2.ply", disp, self.CALIB, depth_range=(0.0, 2.0)) == near
