"""What a camera user meets first, on real files: the OAK-D pairs of the stereodemo wheel with their
calibration (depth range, point clouds), swapped pairs, a search range past the image."""

from __future__ import annotations

import json
import shutil
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from ltnet.cli import main
from ltnet.inference import StereoMatcher
from ltnet.io.calibration import read_calibration
from ltnet.model.loading import PreliminaryWeightsWarning
from ltnet.pair_order import MIN_MATCHED, SWAPPED_FRACTION, check_pair_order

OAKD_PAIRS = (
    "bedroom_chair",
    "corridor",
    "cycles",
    "desk",
    "donkey_toy",
    "kid_bedroom",
    "living_room",
    "pov_controllers",
    "pov_hands",
    "selfie",
    "stairs",
    "toy",
)
# Measured (ltnet.pair_order's docstring): on these real pairs at most 0.01 of the matches lie the
# wrong way in the right order and at least 0.99 swapped; the bounds leave a wide margin to
# SWAPPED_FRACTION = 0.7 on both sides.
RIGHT_ORDER_AT_MOST = 0.1
SWAPPED_AT_LEAST = 0.9


def _rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def _oakd(oakd_dir: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    return _rgb(oakd_dir / f"{name}_left.png"), _rgb(oakd_dir / f"{name}_right.png")


def _read_ply_z(path: Path) -> np.ndarray:
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    vertex = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("r", "u1"), ("g", "u1"), ("b", "u1")])
    return np.frombuffer(raw[end:], dtype=vertex)["z"]


# ------------------------------------------------------------------------ depth range and PLY


@pytest.fixture
def oakd_two(oakd_dir, tmp_path) -> Path:
    """desk and cycles (the issue's worst point clouds) with the calibration, in a folder of their own."""
    folder = tmp_path / "oak-d"
    folder.mkdir()
    for name in ("desk", "cycles"):
        for side in ("left", "right"):
            shutil.copy(oakd_dir / f"{name}_{side}.png", folder)
    shutil.copy(oakd_dir / "stereodemo_calibration.json", folder)
    return folder


def _predict_folder(folder: Path, out: Path, *extra: str) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PreliminaryWeightsWarning)
        return main(
            ["predict", str(folder), "-o", str(out), "--model", "fast", "--threads", "1"]
            + ["--save-npy", "--save-depth", "--ply", "--calib", str(folder / "stereodemo_calibration.json"), *extra]
        )


class TestDepthRange:
    def test_the_issues_command_keeps_only_the_calibrations_depth_range_and_counts_the_rest(
        self, oakd_two, tmp_path, capsys
    ):
        out = tmp_path / "out"
        assert _predict_folder(oakd_two, out) == 0
        printed = capsys.readouterr().out
        calib = read_calibration(oakd_two / "stereodemo_calibration.json")
        report = json.loads((out / "ltnet-predict.json").read_text())
        total = 0
        for name in ("desk", "cycles"):
            disparity = np.load(out / f"{name}.npy")
            depth = np.load(out / f"{name}_depth.npy")
            expected = calib.focal * calib.baseline_m / (disparity.astype(np.float64) + calib.doffs)
            kept = np.isfinite(expected) & (expected >= 1.0) & (expected <= 5.0)  # depth_range [1, 5]
            np.testing.assert_array_equal(np.isfinite(depth), kept)
            z = _read_ply_z(out / f"{name}.ply")
            assert len(z) == kept.sum() and z.min() >= 1.0 and z.max() <= 5.0
            left_out = int((np.isfinite(disparity) & ~kept).sum())
            total += left_out
            assert f" {left_out:>8,}  " in next(line for line in printed.splitlines() if line.startswith(name))
            (record,) = [w for w in report["written"] if w["pair"] == name]
            assert record["depth_left_out"] == left_out  # and the run's report says the same
        assert (
            f"ltnet predict: depth and point cloud keep 1-5 m (the calibration's depth_range): {total:,} of "
            f"{2 * 640 * 480:,} pixels left out over 2 pairs" in printed
        )

    def test_depth_range_on_the_command_line_replaces_the_calibrations(self, oakd_two, tmp_path, capsys):
        out = tmp_path / "out"
        assert _predict_folder(oakd_two, out, "--depth-range", "0.5", "1e9") == 0
        z = np.concatenate([_read_ply_z(out / f"{name}.ply") for name in ("desk", "cycles")])
        calib = read_calibration(oakd_two / "stereodemo_calibration.json")
        one_pixel = calib.focal * calib.baseline_m  # 33.8 m: the far end is never beyond 1 px of disparity
        assert z.min() >= 0.5 and z.max() <= one_pixel * (1 + 1e-6) and z.max() > 5.0
        assert f"keep 0.5-{one_pixel:.3g} m (--depth-range)" in capsys.readouterr().out


# ------------------------------------------------------------------------------ swapped pairs


def _assert_order_verdicts(left: np.ndarray, right: np.ndarray) -> None:
    given, swapped = check_pair_order(left, right), check_pair_order(right, left)
    assert not given.swapped and given.wrong_way <= RIGHT_ORDER_AT_MOST, given
    assert swapped.swapped and swapped.wrong_way >= SWAPPED_AT_LEAST, swapped
    assert min(given.matched, swapped.matched) > 5 * MIN_MATCHED  # a verdict with matches to spare


class TestSwappedPairs:
    @pytest.mark.parametrize("name", OAKD_PAIRS)
    def test_each_oakd_pair_passes_and_fires_swapped(self, oakd_dir, name):
        _assert_order_verdicts(*_oakd(oakd_dir, name))

    def test_the_validation_pairs_pass_and_fire_swapped(self, teddy_pair, samples):
        from ltnet.io.demo import load_demo_pair

        motorcycle = samples / "middlebury2014" / "trainingQ" / "Motorcycle"
        sceneflow = samples / "sceneflow" / "RGB_cleanpass"
        pairs = {
            "Motorcycle (demo)": load_demo_pair()[:2],
            "Teddy": teddy_pair[:2],
            "Motorcycle 2014 Q": (_rgb(motorcycle / "im0.png"), _rgb(motorcycle / "im1.png")),
            "SceneFlow": tuple(_rgb(sceneflow / side / "A-0032-0006.png") for side in ("left", "right")),
        }
        for left, right in pairs.values():
            _assert_order_verdicts(left, right)

    @pytest.mark.parametrize("scene", ["layers", "v2"])
    def test_synthetic_scenes_pass_and_fire_swapped(self, scene):
        from ltnet.data.synthetic import SyntheticConfig, SyntheticStereo

        generator = SyntheticStereo(SyntheticConfig(scene=scene))
        for seed in range(3):
            pair = generator.generate(seed)
            left, right = (np.round(pair[view] * 255).astype(np.uint8) for view in ("left", "right"))
            # Verdicts only: hard synthetic scenes (periodic textures, 190 px of 512) match less
            # cleanly than camera pairs; over seeds 0-299 of each kind: no false alarm, 98 % caught.
            assert not check_pair_order(left, right).swapped and check_pair_order(right, left).swapped

    def test_the_threshold_sits_between_the_measured_orders(self):
        assert RIGHT_ORDER_AT_MOST < SWAPPED_FRACTION < SWAPPED_AT_LEAST

    def test_the_network_on_the_oakd_desk_warns_only_swapped(self, oakd_dir):
        from ltnet.pair_order import SwappedPairWarning

        left, right = _oakd(oakd_dir, "desk")
        half = [cv2.resize(x, (320, 240), interpolation=cv2.INTER_AREA) for x in (left, right)]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PreliminaryWeightsWarning)
            matcher = StereoMatcher(model="fast", threads=1, check_order=True)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", SwappedPairWarning)
            _, confidence = matcher.compute(*half, return_confidence=True)
            _, swapped_confidence = matcher.compute(*half[::-1], return_confidence=True)
        assert [w.category for w in caught] == [SwappedPairWarning]
        # the network's own signal agrees: far less confident swapped
        assert swapped_confidence.mean() < confidence.mean() - 0.1


# ------------------------------------------------------------------------- a range past the image


class TestSearchRangePastTheImage:
    @pytest.mark.parametrize("max_disp", [5000, 100000])
    def test_the_python_api_refuses_it_at_once_naming_the_width(self, oakd_dir, max_disp):
        left, right = _oakd(oakd_dir, "desk")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PreliminaryWeightsWarning)
            matcher = StereoMatcher(max_disp=max_disp, threads=1)
        start = time.perf_counter()
        message = rf"max_disp {max_disp} is wider than the image \(640 px wide: .*give max_disp 640 or less"
        with pytest.raises(ValueError, match=message):
            matcher.compute(left, right)
        assert time.perf_counter() - start < 5  # before any work: 92 s and 16 GB at 5000 before the check

    @pytest.mark.parametrize("max_disp", [5000, 100000])
    def test_the_command_line_refuses_it_before_the_weights_load(
        self, oakd_dir, tmp_path, monkeypatch, capsys, max_disp
    ):
        import ltnet.inference

        loads = []
        monkeypatch.setattr(ltnet.inference, "load_model", lambda *args, **kwargs: loads.append(args))
        start = time.perf_counter()
        code = main(
            [
                "predict",
                str(oakd_dir / "desk_left.png"),
                str(oakd_dir / "desk_right.png"),
                "-o",
                str(tmp_path / "d.png"),
            ]
            + ["--max-disp", str(max_disp)]
        )
        assert code == 2 and loads == [] and time.perf_counter() - start < 5
        assert capsys.readouterr().err == (
            f"ltnet predict: error: --max-disp {max_disp} is wider than the image (640 px wide: its disparities are "
            "below 640); give --max-disp 640 or less\n"
        )
        assert not (tmp_path / "d.png").exists()

    def test_past_the_memory_limit_the_command_line_says_so_in_one_line_naming_public_functions(
        self, oakd_dir, tmp_path, capsys
    ):
        from ltnet.ops import memory_limit

        command = ["predict", str(oakd_dir / "desk_left.png"), str(oakd_dir / "desk_right.png")]
        with warnings.catch_warnings(), memory_limit(10 * 2**20):
            warnings.simplefilter("ignore", PreliminaryWeightsWarning)
            code = main([*command, "-o", str(tmp_path / "d.png"), "--model", "fast", "--threads", "1"])
        err = capsys.readouterr().err.splitlines()
        assert code == 2 and len(err) == 1, err
        assert err[0].startswith(
            "ltnet predict: error: StereoMatcher.compute: the cost volume of 640 x 480 at max_disp 192"
        )
        assert "ltnet.ops.set_memory_limit()" in err[0] and "_limits" not in err[0]
        assert not (tmp_path / "d.png").exists()
