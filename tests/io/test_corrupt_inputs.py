"""Every reader of user files against random, truncated and bit-flipped bytes: a clear error that
names the file (DataFormatError / ValueError / OSError), or a value of the documented kind; never a
crash, a hang or another exception type.

Each case starts from a valid file of the format, so the corruptions land inside real structure
(headers, compressed streams, matrices); seeds make every case reproducible.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from ltnet.data.formats import read_image, read_kitti_disparity, read_pfm, write_kitti_disparity, write_pfm
from ltnet.io.calibration import Calibration, read_calibration
from ltnet.model import LTNet
from ltnet.model.loading import load_model

CASES_PER_KIND = 12
CLEAN_ERRORS = (ValueError, OSError)  # DataFormatError is a ValueError


def _valid_png(path: Path) -> None:
    cv2.imwrite(str(path), np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8))


def _valid_jpg(path: Path) -> None:
    cv2.imwrite(str(path), np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8))


def _valid_pfm(path: Path) -> None:
    write_pfm(path, np.random.default_rng(0).random((12, 16), dtype=np.float32) * 50)


def _valid_png16(path: Path) -> None:
    write_kitti_disparity(path, np.random.default_rng(0).random((12, 16), dtype=np.float32) * 50)


def _valid_middlebury(path: Path) -> None:
    path.write_text("cam0=[500 0 30; 0 500 20; 0 0 1]\ncam1=[500 0 34; 0 500 20; 0 0 1]\ndoffs=4\nbaseline=150\n")


def _valid_stereodemo(path: Path) -> None:
    path.write_text(json.dumps({"fx": 451.0, "cx0": 299.0, "cx1": 299.0, "cy": 255.0, "baseline_meters": 0.075}))


def _valid_opencv(path: Path) -> None:
    storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    storage.write("Q", np.array([[1, 0, 0, -320], [0, 1, 0, -240], [0, 0, 0, 600], [0, 0, 8.3, 0]], np.float64))
    storage.release()


def _valid_kitti(path: Path) -> None:
    p2 = "721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003"
    p3 = "721.5 0 609.6 -339.5 0 721.5 172.9 2.2 0 0 1 0.003"
    path.write_text(f"calib_time: 09-Jan-2012\nP_rect_02: {p2}\nP_rect_03: {p3}\nS_rect_02: 1242 375\n")


def _valid_weights(path: Path) -> None:
    torch.manual_seed(0)
    LTNet(max_disp=32).save(path)


def _check_image(value) -> None:
    assert isinstance(value, np.ndarray) and value.ndim == 3 and value.shape[2] == 3 and value.dtype == np.float32


def _check_pfm(value) -> None:
    assert isinstance(value, np.ndarray) and value.dtype == np.float32 and value.ndim in (2, 3)


def _check_png16(value) -> None:
    disparity, valid = value
    assert disparity.dtype == np.float32 and valid.dtype == bool and disparity.shape == valid.shape


def _check_calibration(value) -> None:
    assert isinstance(value, Calibration)


def _check_weights(value) -> None:
    assert isinstance(value, LTNet)


READERS = {
    # name: (file name, writer of a valid file, reader, check of a returned value)
    "png image": ("img.png", _valid_png, read_image, _check_image),
    "jpeg image": ("img.jpg", _valid_jpg, read_image, _check_image),
    "pfm": ("disp.pfm", _valid_pfm, read_pfm, _check_pfm),
    "16-bit png": ("disp16.png", _valid_png16, read_kitti_disparity, _check_png16),
    "middlebury calib": ("calib.txt", _valid_middlebury, read_calibration, _check_calibration),
    "stereodemo calib": ("calib.json", _valid_stereodemo, read_calibration, _check_calibration),
    "opencv calib": ("stereo.yml", _valid_opencv, read_calibration, _check_calibration),
    "kitti calib": ("calib_cam_to_cam.txt", _valid_kitti, read_calibration, _check_calibration),
    "weights": ("weights.pt", _valid_weights, lambda p: load_model(p, max_disp=32, what="--weights"), _check_weights),
}


def _corrupt(data: bytes, kind: str, seed: int) -> bytes:
    rng = np.random.default_rng(seed)
    if kind == "random":
        return rng.integers(0, 256, int(rng.integers(1, 2 * len(data) + 2)), dtype=np.uint8).tobytes()
    if kind == "truncated":
        return data[: int(rng.integers(0, len(data)))]
    flipped = bytearray(data)  # "flipped": a few bits anywhere
    for position in rng.integers(0, len(data), int(rng.integers(1, 9))):
        flipped[position] ^= 1 << int(rng.integers(0, 8))
    return bytes(flipped)


@pytest.mark.parametrize("corruption", ["random", "truncated", "flipped"])
@pytest.mark.parametrize("reader", list(READERS))
def test_a_corrupt_file_gives_a_clear_error_naming_it_or_a_valid_value(tmp_path, reader, corruption):
    name, write_valid, read, check = READERS[reader]
    valid = tmp_path / f"valid_{name}"
    write_valid(valid)
    check(read(valid))  # the starting file is valid
    data = valid.read_bytes()
    for seed in range(CASES_PER_KIND):
        path = tmp_path / f"{seed}_{name}"
        path.write_bytes(_corrupt(data, corruption, seed))
        try:
            # Warnings (the OpenCV reader's baseline warning on a flipped digit) are allowed.
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                value = read(path)
        except CLEAN_ERRORS as error:
            assert path.name in str(error), f"{reader}/{corruption}/{seed}: the message does not name the file: {error}"
        else:
            check(value)
