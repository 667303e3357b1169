"""The ``ltnet`` command line: predict (pair, folders, demo), info, errors."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn as nn

import ltnet.inference
import ltnet.io.demo
from ltnet.cli import build_parser, main
from ltnet.data.formats import read_pfm
from ltnet.inference import NoDefaultWeightsWarning

H, W = 40, 70
MAX_DISP = 32
# The stand-in's disparity: column index modulo RAMP_PERIOD, so every row has zeros (no depth).
RAMP_PERIOD = 8


class Ramp(nn.Module):
    """Stand-in with LTNet's eval interface: disparity = column index % 8 (pixels)."""

    def __init__(self, max_disp: int) -> None:
        super().__init__()
        self.max_disp = max_disp

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        B, _, height, width = left.shape
        columns = torch.arange(width, dtype=torch.float32) % RAMP_PERIOD
        return columns.expand(B, 1, height, width).clone()


def expected_disparity(height: int = H, width: int = W) -> np.ndarray:
    return np.broadcast_to(np.arange(width, dtype=np.float32) % RAMP_PERIOD, (height, width))


@pytest.fixture
def ramp(monkeypatch):
    """Replace the network by the stand-in wherever the CLI builds a matcher."""

    def fake_load_model(weights=None, *, max_disp=192, model=None):
        return Ramp(max_disp)

    monkeypatch.setattr(ltnet.inference, "load_model", fake_load_model)


def write_pair(folder: Path, name: str = "pair.png", grey16: bool = False, seed: int = 0) -> tuple[Path, Path]:
    rng = np.random.default_rng(seed)
    left = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)
    if grey16:
        left, right = (x[..., 0].astype(np.uint16) * 257 for x in (left, right))
    (folder / "left").mkdir(exist_ok=True)
    (folder / "right").mkdir(exist_ok=True)
    paths = folder / "left" / name, folder / "right" / name
    for path, image in zip(paths, (left, right)):
        assert cv2.imwrite(str(path), image)
    return paths


def read_ply(path: Path) -> tuple[list[str], bytes]:
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    return raw[:end].decode("ascii").splitlines(), raw[end:]


def vertex_count(header: list[str]) -> int:
    return int(next(line for line in header if line.startswith("element vertex")).split()[-1])


class TestPredictPair:
    def test_writes_png_npy_pfm_png16(self, tmp_path, ramp):
        left, right = write_pair(tmp_path)
        out = tmp_path / "out" / "disp.png"
        out.parent.mkdir()
        code = main(
            [
                "predict",
                str(left),
                str(right),
                "-o",
                str(out),
                "--max-disp",
                str(MAX_DISP),
                "--save-npy",
                "--save-pfm",
                "--save-png16",
                str(tmp_path / "kitti.png"),
            ]
        )
        assert code == 0
        colour = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
        assert colour.shape == (H, W, 3) and colour.dtype == np.uint8
        disp = np.load(out.with_suffix(".npy"))
        assert disp.dtype == np.float32
        np.testing.assert_array_equal(disp, expected_disparity())
        np.testing.assert_array_equal(read_pfm(out.with_suffix(".pfm")), disp)
        png16 = cv2.imread(str(tmp_path / "kitti.png"), cv2.IMREAD_UNCHANGED)
        assert png16.dtype == np.uint16
        np.testing.assert_array_equal(png16, np.round(disp * 256).astype(np.uint16))

    def test_depth_and_ply_from_focal_and_baseline(self, tmp_path, ramp):
        left, right = write_pair(tmp_path)
        out = tmp_path / "disp.png"
        focal, baseline = 100.0, 0.12
        code = main(
            [
                "predict",
                str(left),
                str(right),
                "-o",
                str(out),
                "--max-disp",
                str(MAX_DISP),
                "--focal",
                str(focal),
                "--baseline",
                str(baseline),
                "--save-depth",
                "--ply",
            ]
        )
        assert code == 0
        disp = expected_disparity()
        with np.errstate(divide="ignore"):
            expected = np.where(disp > 0, baseline * focal / disp, np.inf)
        depth = np.load(tmp_path / "disp_depth.npy")
        np.testing.assert_allclose(depth, expected, rtol=1e-6)
        header, body = read_ply(tmp_path / "disp.ply")
        assert header[1] == "format binary_little_endian 1.0"
        valid = int((disp > 0).sum())  # zero disparity: at infinity, skipped
        assert vertex_count(header) == valid
        assert [line.split()[-1] for line in header if line.startswith("property")] == [
            "x",
            "y",
            "z",
            "red",
            "green",
            "blue",
        ]
        vertices = np.frombuffer(
            body, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")]
        )
        assert len(vertices) == valid
        np.testing.assert_allclose(np.sort(vertices["z"]), np.sort(expected[disp > 0]), rtol=1e-6)

    def test_ascii_ply_and_pfm_depth_from_middlebury_calib(self, tmp_path, ramp):
        left, right = write_pair(tmp_path)
        calib = tmp_path / "calib.txt"
        calib.write_text(
            "cam0=[500 0 30; 0 500 20; 0 0 1]\ncam1=[500 0 34; 0 500 20; 0 0 1]\n"
            f"doffs=4\nbaseline=150\nwidth={W}\nheight={H}\nndisp=32\n"
        )
        code = main(
            [
                "predict",
                str(left),
                str(right),
                "-o",
                str(tmp_path / "d.png"),
                "--max-disp",
                "32",
                "--calib",
                str(calib),
                "--save-depth",
                str(tmp_path / "depth.pfm"),
                "--ply",
                str(tmp_path / "cloud.ply"),
                "--ply-ascii",
            ]
        )
        assert code == 0
        # depth = baseline * f / (d + doffs), baseline in mm -> metres.
        expected = 0.150 * 500 / (expected_disparity() + 4)
        np.testing.assert_allclose(read_pfm(tmp_path / "depth.pfm"), expected, rtol=1e-6)
        header, body = read_ply(tmp_path / "cloud.ply")
        assert header[1] == "format ascii 1.0"
        rows = np.loadtxt(body.decode().splitlines())
        assert vertex_count(header) == len(rows) == H * W  # doffs > 0: every pixel has a depth
        # The pixel (0, 0): x = (0 - cx) z / f, y = (0 - cy) z / f.
        z = expected[0, 0]
        np.testing.assert_allclose(rows[0, :3], [-30 * z / 500, -20 * z / 500, z], rtol=1e-5)

    def test_reads_16_bit_grey_png(self, tmp_path, ramp):
        left, right = write_pair(tmp_path, grey16=True)
        assert main(["predict", str(left), str(right), "-o", str(tmp_path / "d.png"), "--max-disp", "32"]) == 0
        assert (tmp_path / "d.png").is_file()

    def test_real_model_end_to_end(self, tmp_path, capsys, default_weights_caveat):
        left, right = write_pair(tmp_path)
        out = tmp_path / "d.png"
        code = main(
            [
                "predict",
                str(left),
                str(right),
                "-o",
                str(out),
                "--max-disp",
                str(MAX_DISP),
                "--threads",
                "1",
                "--save-npy",
                "--color-scale",
                "max-disp",
            ]
        )
        assert code == 0
        disp = np.load(tmp_path / "d.npy")
        assert disp.shape == (H, W) and np.isfinite(disp).all()
        err = capsys.readouterr().err
        # The default weights' caveat (preliminary weights, or none shipped) is one warning line;
        # plain trained weights print none.
        caveat = default_weights_caveat("predict")
        if caveat is None:
            assert "warning:" not in err
        else:
            assert caveat in err and err.count("warning:") == 1
        assert "Traceback" not in err and "UserWarning" not in err


class TestPredictFolders:
    def test_predicts_every_same_named_pair(self, tmp_path, ramp, capsys):
        write_pair(tmp_path, "a.png", seed=1)
        write_pair(tmp_path, "b.png", seed=2)
        cv2.imwrite(str(tmp_path / "left" / "lonely.png"), np.zeros((H, W), np.uint8))
        out = tmp_path / "results"
        code = main(
            [
                "predict",
                str(tmp_path / "left"),
                str(tmp_path / "right"),
                "-o",
                str(out),
                "--max-disp",
                "32",
                "--save-npy",
                "--save-png16",
            ]
        )
        assert code == 0
        assert sorted(p.name for p in out.iterdir()) == [
            "a.npy",
            "a.png",
            "a_disp16.png",
            "b.npy",
            "b.png",
            "b_disp16.png",
        ]
        stdout = capsys.readouterr().out
        assert "a.png" in stdout and "b.png" in stdout and "s per pair" in stdout

    def test_refuses_explicit_paths_in_folder_mode(self, tmp_path, ramp, capsys):
        write_pair(tmp_path)
        code = main(
            [
                "predict",
                str(tmp_path / "left"),
                str(tmp_path / "right"),
                "-o",
                str(tmp_path / "o"),
                "--save-npy",
                str(tmp_path / "x.npy"),
            ]
        )
        assert code == 2
        assert "--save-npy take no PATH" in capsys.readouterr().err


class TestPredictDemo:
    def test_demo_prints_errors_against_ground_truth(self, tmp_path, ramp, monkeypatch, capsys):
        # The real pair is 500 x 741; a crop keeps the test fast (the loader has its own test).
        left, right, gt = ltnet.io.demo.load_demo_pair()
        crop = (slice(200, 240), slice(300, 370))
        monkeypatch.setattr(ltnet.io.demo, "load_demo_pair", lambda: (left[crop], right[crop], gt[crop]))
        out = tmp_path / "demo" / "moto.png"
        assert main(["predict", "--demo", "-o", str(out), "--max-disp", "64", "--ply"]) == 0
        assert out.is_file() and (tmp_path / "demo" / "moto.ply").is_file()
        stdout = capsys.readouterr().out
        known = np.isfinite(gt[crop])
        errors = np.abs(expected_disparity() - gt[crop])[known]
        assert f"EPE {errors.mean():.2f} px" in stdout
        assert f"bad-3 {100 * (errors > 3).mean():.1f} %" in stdout
        # The note is there exactly while no trained default weights ship.
        assert ("random weights: meaningless" in stdout) == (not ltnet.inference.default_weights_available())


class TestErrors:
    def test_missing_file_exits_2_naming_it(self, tmp_path, ramp, capsys):
        left, _ = write_pair(tmp_path)
        missing = tmp_path / "right" / "missing.png"
        code = main(["predict", str(left), str(missing), "-o", str(tmp_path / "d.png")])
        assert code == 2
        err = capsys.readouterr().err
        assert str(missing) in err and len(err.strip().splitlines()) == 1
        assert "Traceback" not in err

    def test_unreadable_image_exits_2_naming_it(self, tmp_path, ramp, capsys):
        left, right = write_pair(tmp_path)
        right.write_bytes(b"not a png")
        assert main(["predict", str(left), str(right), "-o", str(tmp_path / "d.png")]) == 2
        assert str(right) in capsys.readouterr().err

    def test_size_mismatch_exits_2(self, tmp_path, ramp, capsys):
        left, right = write_pair(tmp_path)
        cv2.imwrite(str(right), np.zeros((H, W + 1, 3), np.uint8))
        assert main(["predict", str(left), str(right), "-o", str(tmp_path / "d.png")]) == 2
        assert "same shape" in capsys.readouterr().err

    def test_ply_without_calibration_exits_2(self, tmp_path, ramp, capsys):
        left, right = write_pair(tmp_path)
        assert main(["predict", str(left), str(right), "-o", str(tmp_path / "d.png"), "--ply"]) == 2
        assert "need a calibration" in capsys.readouterr().err

    def test_bad_max_disp_exits_2(self, tmp_path, capsys):
        left, right = write_pair(tmp_path)
        code = main(["predict", str(left), str(right), "-o", str(tmp_path / "d.png"), "--max-disp", "0"])
        assert code == 2
        assert "max_disp must be a positive int (pixels), got 0" in capsys.readouterr().err

    def test_a_range_off_the_multiple_is_rounded_up_and_said_once(self, tmp_path, ramp, capsys):
        left, right = write_pair(tmp_path)
        assert main(["predict", str(left), str(right), "-o", str(tmp_path / "d.png"), "--max-disp", "50"]) == 0
        err = capsys.readouterr().err
        assert err.count("--max-disp 50: the network searches 64 px") == 1

    def test_missing_file_through_python_m_has_no_traceback(self, tmp_path):
        result = subprocess.run(
            [sys.executable, "-m", "ltnet", "predict", "nope_l.png", "nope_r.png", "-o", str(tmp_path / "d.png")],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            timeout=120,
        )
        assert result.returncode == 2
        assert "nope_l.png" in result.stderr and "Traceback" not in result.stderr


class TestInfo:
    def test_prints_versions_kernels_threads_and_cpu(self, capsys):
        assert main(["info"]) == 0
        out = capsys.readouterr().out
        assert f"torch             {torch.__version__}" in out
        assert "native kernels    loaded" in out
        assert f"torch threads     {torch.get_num_threads()}" in out
        assert "cpu capability" in out and "built with torch" in out


class TestParser:
    def test_subcommands_are_registered_by_function(self):
        parser = build_parser()
        args = parser.parse_args(["info"])
        assert args.command == "info" and callable(args.handler)

    def test_no_command_is_a_usage_error(self):
        with pytest.raises(SystemExit) as exit_info:
            main([])
        assert exit_info.value.code == 2


def test_default_weights_warning_class_is_public():
    assert issubclass(NoDefaultWeightsWarning, UserWarning)


class TestVisualize:
    """The library functions behind the CLI's outputs."""

    def test_colorize_draws_non_finite_black_and_saturates_at_vmax(self):
        from ltnet.visualize import colorize_disparity

        disp = np.array([[0.0, 10.0, 20.0, np.nan, np.inf]], dtype=np.float32)
        rgb = colorize_disparity(disp, vmax=10.0)
        assert rgb.shape == (1, 5, 3) and rgb.dtype == np.uint8
        np.testing.assert_array_equal(rgb[0, 1], rgb[0, 2])  # 20 px saturates at vmax = 10
        assert (rgb[0, 3:] == 0).all()
        assert not (rgb[0, 0] == rgb[0, 1]).all()

    def test_colorize_defaults_to_the_99th_percentile(self):
        from ltnet.visualize import colorize_disparity

        disp = np.linspace(0, 100, 1001, dtype=np.float32)[None]
        disp[0, -1] = 1e6  # one wild pixel must not wash out the rest
        rgb = colorize_disparity(disp)
        np.testing.assert_array_equal(rgb[0, 990], rgb[0, -1])
        assert not (rgb[0, 500] == rgb[0, -1]).all()


def test_folder_mode_refuses_to_write_into_an_input_folder(tmp_path, ramp, capsys):
    write_pair(tmp_path)
    code = main(["predict", str(tmp_path / "left"), str(tmp_path / "right"), "-o", str(tmp_path / "left")])
    assert code == 2
    assert "must not be an input folder" in capsys.readouterr().err


def test_folder_mode_refuses_the_same_folder_twice(tmp_path, ramp, capsys):
    # Each image would be its own right view: disparity 0 everywhere, and exit code 0.
    write_pair(tmp_path)
    out = tmp_path / "out"
    code = main(["predict", str(tmp_path / "left"), str(tmp_path / "left"), "-o", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    assert "left_dir and right_dir are the same folder" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_folder_mode_names_a_missing_calibration_file_before_any_work(tmp_path, ramp, capsys):
    write_pair(tmp_path)
    out = tmp_path / "out"
    code = main(
        [
            "predict",
            str(tmp_path / "left"),
            str(tmp_path / "right"),
            "-o",
            str(out),
            "--ply",
            "--calib",
            str(tmp_path / "missing_calib.txt"),
        ]
    )
    assert code == 2
    assert "missing_calib.txt" in capsys.readouterr().err and not out.exists()


class TestQuiet:
    def test_a_single_pair_says_what_it_wrote_and_quiet_silences_it(self, tmp_path, ramp, capsys):
        left, right = write_pair(tmp_path)
        out = tmp_path / "d.png"
        assert main(["predict", str(left), str(right), "-o", str(out), "--save-npy"]) == 0
        printed = capsys.readouterr().out
        assert str(out) in printed and str(tmp_path / "d.npy") in printed and " s; wrote " in printed
        assert main(["predict", str(left), str(right), "-o", str(out), "--quiet"]) == 0
        assert capsys.readouterr().out == ""


class TestLayouts:
    def test_one_folder_of_x_left_x_right_pairs(self, tmp_path, ramp, capsys):
        rig = tmp_path / "rig"
        rig.mkdir()
        for name in ("a", "b"):
            left, right = write_pair(tmp_path, f"{name}.png")
            left.rename(rig / f"{name}_left.png")
            right.rename(rig / f"{name}_right.png")
        assert main(["predict", str(rig), "-o", str(tmp_path / "out")]) == 0
        assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.png", "b.png"]
        assert "2 pairs" in capsys.readouterr().out

    def test_a_pair_list(self, tmp_path, ramp):
        left, right = write_pair(tmp_path, "x.png")
        listing = tmp_path / "pairs.txt"
        listing.write_text(f"{left} {right}\n")
        assert main(["predict", "--pairs", str(listing), "-o", str(tmp_path / "out")]) == 0
        assert (tmp_path / "out" / "x.png").is_file()

    def test_one_file_alone_and_pairs_with_positionals_are_refused(self, tmp_path, capsys):
        left, _ = write_pair(tmp_path)
        assert main(["predict", str(left), "-o", str(tmp_path / "o.png")]) == 2
        assert "with one LEFT it must be a folder of pairs" in capsys.readouterr().err
        assert main(["predict", str(left), "--pairs", "p.txt", "-o", str(tmp_path / "o")]) == 2
        assert "--pairs LIST takes no LEFT RIGHT" in capsys.readouterr().err

    def test_a_folder_without_pairs_is_a_clear_error(self, tmp_path, capsys):
        (tmp_path / "empty").mkdir()
        assert main(["predict", str(tmp_path / "empty"), "-o", str(tmp_path / "out")]) == 2
        assert "no stereo pairs found" in capsys.readouterr().err


class TestEarlyErrors:
    def test_an_output_under_a_file_fails_before_inference_naming_it(self, tmp_path, ramp, capsys, monkeypatch):
        left, right = write_pair(tmp_path)
        blocker = tmp_path / "afile"
        blocker.write_text("")
        calls = []
        monkeypatch.setattr("ltnet.cli.predict._make_matcher", lambda args: calls.append(1))
        for extra in (
            ["-o", str(blocker / "d.png")],
            ["-o", str(tmp_path / "d.png"), "--save-npy", str(blocker / "d.npy")],
        ):
            assert main(["predict", str(left), str(right), *extra]) == 2
            err = capsys.readouterr().err
            assert f"cannot write {blocker}/d." in err and f"{blocker} is a file, not a folder" in err
        assert calls == []  # refused before the weights load or inference

    def test_folder_mode_out_dir_that_is_a_file(self, tmp_path, ramp, capsys):
        write_pair(tmp_path)
        blocker = tmp_path / "afile"
        blocker.write_text("")
        assert main(["predict", str(tmp_path / "left"), str(tmp_path / "right"), "-o", str(blocker)]) == 2
        assert f"out_dir {blocker} is a file" in capsys.readouterr().err
