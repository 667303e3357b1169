"""The ``ltnet`` command line: predict (pair, folders, demo), info, errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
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

    def test_depth_and_ply_from_focal_and_baseline(self, tmp_path, ramp, capsys):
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
            # no depth range given: out to 1 px of disparity (MIN_DISPARITY_PX); zero is left out
            expected = np.where(disp >= 1, baseline * focal / disp, np.nan)
        depth = np.load(tmp_path / "disp_depth.npy")
        np.testing.assert_allclose(depth, expected, rtol=1e-6)
        left_out = int((disp < 1).sum())
        assert (
            f"ltnet predict: depth and point cloud keep 0-12 m (no depth range given: out to 1 px of disparity): "
            f"{left_out:,} of {H * W:,} pixels left out\n" in capsys.readouterr().out
        )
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
            "ltnet-predict.json",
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
        assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["a.png", "b.png", "ltnet-predict.json"]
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
        listing = tmp_path / "p.txt"
        listing.write_text("")
        assert main(["predict", str(left), "--pairs", str(listing), "-o", str(tmp_path / "o")]) == 2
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


class TestInputsNamedFirst:
    """A missing input is named as missing before anything else; an image that an optional PATH
    took is named as taken (issue 29, item 3)."""

    def test_missing_folders_are_named_as_missing_not_blamed_on_the_output(self, tmp_path, capsys):
        left, right = tmp_path / "nosuch_l", tmp_path / "nosuch_r"
        assert main(["predict", f"{left}/", f"{right}/", "-o", f"{tmp_path / 'x'}/"]) == 2
        err = capsys.readouterr().err
        assert err == f"ltnet predict: error: LEFT {left} does not exist; RIGHT {right} does not exist\n"

    def test_a_missing_single_folder_is_named_as_missing(self, tmp_path, capsys):
        assert main(["predict", str(tmp_path / "nosuchdir"), "-o", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert f"LEFT {tmp_path / 'nosuchdir'} does not exist" in err and "folder of pairs" not in err

    def test_a_missing_calibration_or_weights_comes_before_the_output_check(self, tmp_path, capsys):
        left, right = write_pair(tmp_path)
        for option in ("--calib", "--weights"):
            missing = tmp_path / f"nosuch{option}"
            assert main(["predict", str(left), str(right), "-o", str(tmp_path / "x.txt"), option, str(missing)]) == 2
            err = capsys.readouterr().err
            assert f"{option} {missing} does not exist" in err and "-o must be" not in err

    def test_an_optional_path_before_left_right_says_it_took_the_left_image(self, tmp_path, ramp, capsys):
        left, right = write_pair(tmp_path)
        before = left.read_bytes()
        out = tmp_path / "out.png"
        assert main(["predict", "--save-npy", str(left), str(right), "-o", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"--save-npy took {left} as its PATH" in err and "with one LEFT" not in err
        assert f"(ltnet predict {left} {right} -o {out} --save-npy)" in err
        assert left.read_bytes() == before and not out.exists()
        assert main(["predict", str(left), str(right), "-o", str(out), "--save-npy"]) == 0  # as the message says

    def test_an_optional_path_before_the_folders_says_it_took_the_left_folder(self, tmp_path, ramp, capsys):
        write_pair(tmp_path)
        lefts, rights = tmp_path / "left", tmp_path / "right"
        assert main(["predict", "--save-png16", str(lefts), str(rights), "-o", str(tmp_path / "out")]) == 2
        err = capsys.readouterr().err
        assert f"--save-png16 took {lefts} as its PATH" in err and "no stereo pairs found" not in err
        assert not (tmp_path / "out").exists()


def _oakd_rig(oakd_dir: Path, folder: Path) -> Path:
    """The twelve OAK-D pairs at a quarter size, x_left.png / x_right.png."""
    folder.mkdir()
    for path in sorted(oakd_dir.glob("*_left.png")) + sorted(oakd_dir.glob("*_right.png")):
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert cv2.imwrite(str(folder / path.name), cv2.resize(image, (160, 120), interpolation=cv2.INTER_AREA))
    return folder


class TestCtrlC:
    """Ctrl-C exits 130 with one line: what was done and how to go on (issue 29, item 5)."""

    def test_an_interrupted_folder_run_says_what_it_wrote_and_resume_finishes_it(
        self, tmp_path, ramp, monkeypatch, capsys
    ):
        for seed, name in enumerate(("a.png", "b.png", "c.png")):
            write_pair(tmp_path, name, seed=seed)
        real_compute, calls = ltnet.inference.StereoMatcher.compute, []

        def compute(self, *args, **kwargs):
            calls.append(1)
            if len(calls) == 2:
                raise KeyboardInterrupt
            return real_compute(self, *args, **kwargs)

        monkeypatch.setattr(ltnet.inference.StereoMatcher, "compute", compute)
        out = tmp_path / "out"
        args = ["predict", str(tmp_path / "left"), str(tmp_path / "right"), "-o", str(out), "--max-disp", "32", "-q"]
        assert main(args) == 130
        assert capsys.readouterr().err.splitlines() == [
            f"ltnet predict: interrupted after 1 of 3 pairs (1 written, 0 skipped, 0 failed); report "
            f"{out / 'ltnet-predict.json'}; run the same command with --resume to predict only the rest"
        ]
        assert json.loads((out / "ltnet-predict.json").read_text())["status"] == "interrupted"
        assert main([*args, "--resume"]) == 0
        record = json.loads((out / "ltnet-predict.json").read_text())
        assert [e["pair"] for e in record["skipped"]] == ["a"] and [e["pair"] for e in record["written"]] == ["b", "c"]

    def test_an_interrupted_single_pair_says_to_run_it_again(self, tmp_path, ramp, monkeypatch, capsys):
        left, right = write_pair(tmp_path)

        def interrupted(self, *args, **kwargs):
            raise KeyboardInterrupt

        monkeypatch.setattr(ltnet.inference.StereoMatcher, "compute", interrupted)
        assert main(["predict", str(left), str(right), "-o", str(tmp_path / "d.png")]) == 130
        err = capsys.readouterr().err
        assert err.endswith("ltnet predict: interrupted; no file is left half-written: run the same command again\n")
        assert not (tmp_path / "d.png").exists()

    def test_sigint_to_the_command_exits_130_with_one_line(self, oakd_dir, tmp_path, default_weights_caveat):
        rig, out = _oakd_rig(oakd_dir, tmp_path / "rig"), tmp_path / "out"
        command = [sys.executable, "-m", "ltnet", "predict", str(rig), "-o", str(out), "--max-disp", "32"]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        run = subprocess.Popen([*command, "--threads", "1", "-q"], stderr=subprocess.PIPE, text=True, env=env)
        deadline = time.monotonic() + 120
        # the second pair's file: the first pair is then recorded as written (its file alone
        # may come a moment before its record)
        while len(list(out.glob("*.png"))) < 2 and run.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        run.send_signal(signal.SIGINT)  # long before the twelfth
        _, err = run.communicate(timeout=120)
        assert run.returncode == 130, err
        lines = [line for line in err.splitlines() if line != default_weights_caveat("predict")]
        assert len(lines) == 1, err
        assert lines[0].startswith("ltnet predict: interrupted after ") and " of 12 pairs (" in lines[0]
        assert lines[0].endswith("; run the same command with --resume to predict only the rest")
        record = json.loads((out / "ltnet-predict.json").read_text())
        assert record["status"] == "interrupted" and 1 <= len(record["written"]) < 12


class TestCameraUser:
    """Issue 29: swapped pairs, the depth range, the folder table, unpaired images on the command line."""

    def test_a_swapped_pair_prints_one_warning_line_and_still_writes(self, oakd_dir, tmp_path, ramp, capsys):
        rig = _oakd_rig(oakd_dir, tmp_path / "rig")
        left, right = rig / "desk_left.png", rig / "desk_right.png"
        assert main(["predict", str(left), str(right), "-o", str(tmp_path / "ok.png"), "--max-disp", "32"]) == 0
        assert "warning" not in capsys.readouterr().err
        assert main(["predict", str(right), str(left), "-o", str(tmp_path / "swapped.png"), "--max-disp", "32"]) == 0
        warned = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
        assert len(warned) == 1 and warned[0].startswith("ltnet predict: warning: left and right look swapped: ")
        assert "Pass the left camera's image first" in warned[0] and (tmp_path / "swapped.png").is_file()

    def test_in_a_folder_the_warning_names_the_swapped_pair(self, oakd_dir, tmp_path, ramp, capsys):
        rig = _oakd_rig(oakd_dir, tmp_path / "rig")
        (rig / "desk_left.png").rename(rig / "tmp.png")
        (rig / "desk_right.png").rename(rig / "desk_left.png")
        (rig / "tmp.png").rename(rig / "desk_right.png")
        assert main(["predict", str(rig), "-o", str(tmp_path / "out"), "--max-disp", "32", "-q"]) == 0
        warned = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
        assert len(warned) == 1 and warned[0].startswith("ltnet predict: warning: desk: left and right look swapped")

    def test_the_folder_table_lists_every_kind_written_and_what_depth_left_out(self, tmp_path, ramp, capsys):
        write_pair(tmp_path, "a.png", seed=1)
        write_pair(tmp_path, "b.png", seed=2)
        out = tmp_path / "out"
        command = ["predict", str(tmp_path / "left"), str(tmp_path / "right"), "-o", str(out), "--max-disp", "32"]
        assert main([*command, "--save-npy", "--save-depth", "--ply", "--focal", "100", "--baseline", "0.12"]) == 0
        lines = capsys.readouterr().out.splitlines()
        left_out = int((expected_disparity() < 1).sum())  # the ramp's zero columns: below 1 px
        assert lines[0].split() == ["pair", "size", "seconds", "left", "out", "written"]
        for name, line in zip("ab", lines[1:3]):
            assert line.startswith(name) and f" {left_out:>8,}  " in line
            assert line.endswith(f"{out / name}.png, {name}.npy, {name}_depth.npy, {name}.ply")
        assert lines[-1] == (
            "ltnet predict: depth and point cloud keep 0-12 m (no depth range given: out to 1 px of disparity): "
            f"{2 * left_out:,} of {2 * H * W:,} pixels left out over 2 pairs"
        )

    def test_an_unpaired_image_is_named_in_a_warning_line(self, tmp_path, ramp, capsys):
        write_pair(tmp_path, "a.png")
        cv2.imwrite(str(tmp_path / "left" / "lonely.png"), np.zeros((H, W), np.uint8))
        assert main(["predict", str(tmp_path / "left"), str(tmp_path / "right"), "-o", str(tmp_path / "o"), "-q"]) == 0
        assert capsys.readouterr().err.splitlines() == [
            f"ltnet predict: warning: pair_folders: 1 image in {tmp_path / 'left'} and {tmp_path / 'right'} without "
            f"a partner, skipped: {tmp_path / 'left' / 'lonely.png'} (no {tmp_path / 'right' / 'lonely.png'})"
        ]

    @pytest.mark.parametrize(
        "extra, message",
        [
            (["--depth-range", "5", "1", "--ply"], "--depth-range MIN MAX must be metres with 0 <= MIN < MAX, got 5 1"),
            (["--depth-range", "-1", "5", "--ply"], "0 <= MIN < MAX, got -1 5"),
            (["--depth-range", "1", "5"], "--depth-range goes with --save-depth or --ply"),
        ],
    )
    def test_a_bad_depth_range_is_a_usage_error(self, tmp_path, ramp, capsys, extra, message):
        left, right = write_pair(tmp_path)
        command = ["predict", str(left), str(right), "-o", str(tmp_path / "d.png"), "--focal", "100"]
        assert main([*command, "--baseline", "0.1", *extra]) == 2
        assert message in capsys.readouterr().err and not (tmp_path / "d.png").exists()

    def test_depth_range_on_a_single_pair(self, tmp_path, ramp, capsys):
        left, right = write_pair(tmp_path)
        command = ["predict", str(left), str(right), "-o", str(tmp_path / "d.png"), "--focal", "100"]
        assert main([*command, "--baseline", "0.12", "--save-depth", "--depth-range", "2", "5"]) == 0
        depth = np.load(tmp_path / "d_depth.npy")
        # depth 12 / d for the ramp's d = 0..7: 12, 6, 4, 3, 2.4, 2, 1.7 -> kept 4, 3, 2.4, 2
        kept = np.isin(expected_disparity(), [3, 4, 5, 6])
        np.testing.assert_array_equal(np.isfinite(depth), kept)
        assert (
            f"keep 2-5 m (--depth-range): {H * W - kept.sum():,} of {H * W:,} pixels left out"
            in capsys.readouterr().out
        )
