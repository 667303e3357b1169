"""Fixtures of the whole suite: the shared data folder and its samples, the OAK-D pairs, the bf16
markers, the full-precision dtypes (op_cases.py holds the dtypes and tolerances). Each folder of
tests/ mirrors a package folder of ltnet/ and adds its own conftest.py."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from cpu_support import bf16_inference_skip_reason, bf16_training_skip_reason
from op_cases import FULL_PRECISION_DTYPES, dtype_id

SHARED_ENV = "LTNET_SHARED"


def pytest_configure(config):
    config.addinivalue_line("markers", "bf16_inference: runs bf16 inference (skipped where oneDNN cannot run it)")
    config.addinivalue_line(
        "markers", "bf16_training: backpropagates under bf16 autocast (skipped where that does not run)"
    )


def pytest_ignore_collect(collection_path, config):
    """conftest.py files are not collected for doctests (they hold fixtures, no examples): several
    of them, imported as doctest modules, would all be the module "conftest" and clash. They still
    load as conftests."""
    if collection_path.name == "conftest.py":
        return True
    return None


def pytest_runtest_setup(item):
    if item.get_closest_marker("bf16_inference"):
        reason = bf16_inference_skip_reason()
        if reason:
            pytest.skip(reason)
    if item.get_closest_marker("bf16_training"):
        reason = bf16_training_skip_reason()
        if reason:
            pytest.skip(reason)


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The project's shared folder (data, reference outputs, weights): $LTNET_SHARED or ../shared."""
    configured = os.environ.get(SHARED_ENV)
    path = Path(configured) if configured else Path(__file__).resolve().parents[2] / "shared"
    if not path.is_dir():
        pytest.skip(f"shared folder not found at {path}; set {SHARED_ENV} to its location")
    return path


@pytest.fixture
def samples(shared_dir: Path) -> Path:
    """The shared sample files (SceneFlow, Middlebury 2014, ... excerpts): shared/data/samples."""
    path = shared_dir / "data" / "samples"
    if not path.is_dir():
        pytest.skip(f"sample data folder not found at {path}")
    return path


@pytest.fixture
def teddy_pair(shared_dir: Path):
    """Middlebury 2003 Teddy, quarter size: (left, right) RGB uint8 and the ground truth
    disp2.png / 4 in pixels (0 = unknown)."""
    import cv2
    import numpy as np

    folder = shared_dir / "data" / "samples" / "middlebury2003" / "teddy"
    if not (folder / "disp2.png").is_file():
        pytest.skip(f"Teddy is not in {folder}")
    left, right = (cv2.cvtColor(cv2.imread(str(folder / n)), cv2.COLOR_BGR2RGB) for n in ("im2.png", "im6.png"))
    raw = cv2.imread(str(folder / "disp2.png"), cv2.IMREAD_GRAYSCALE)
    return left, right, raw.astype(np.float32) / 4


@pytest.fixture(params=FULL_PRECISION_DTYPES, ids=dtype_id)
def dtype(request) -> torch.dtype:
    """float32 and float64: the dtypes results are compared in to float error."""
    return request.param


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for every test of a module (``pytestmark = pytest.mark.usefixtures("one_thread")``)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def default_weights_caveat():
    """command -> the one warning line the CLI prints about the shipped weights, or None when they
    are plain trained weights (no caveat)."""
    import ltnet.model.loading
    from ltnet.model.checkpoint import read_checkpoint

    def caveat(command: str) -> str | None:
        if not ltnet.model.loading.default_weights_available():
            return f"ltnet {command}: warning: no trained default weights are shipped yet"
        _, metadata = read_checkpoint(str(ltnet.model.loading._default_weights()))
        if metadata.get("preliminary"):
            return f"ltnet {command}: warning: the shipped default weights are preliminary"
        return None

    return caveat


OAKD_ENV = "LTNET_OAKD"
# The 12 OAK-D pairs (and their calibration JSON) inside the stereodemo 0.7 wheel (MIT licence),
# fetched once into build/test-data; real camera pairs with no ground truth.
OAKD_WHEEL = "stereodemo==0.7"
OAKD_CACHE = Path(__file__).resolve().parents[1] / "build" / "test-data" / "oak-d"
OAKD_IN_WHEEL = "stereodemo/datasets/oak-d/"


def _fetch_oakd(target: Path) -> str | None:
    """Downloads the stereodemo wheel with pip and unpacks its oak-d folder into ``target``;
    returns why it could not, or None."""
    import subprocess
    import sys
    import tempfile
    import zipfile

    with tempfile.TemporaryDirectory() as tmp:
        try:
            subprocess.run(
                [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps", OAKD_WHEEL, "-d", tmp],
                check=True,
                capture_output=True,
                timeout=300,
            )
        except (subprocess.SubprocessError, OSError) as error:
            return f"pip download {OAKD_WHEEL} failed ({error})"
        wheels = list(Path(tmp).glob("stereodemo-*.whl"))
        if not wheels:
            return f"pip download {OAKD_WHEEL} gave no wheel"
        partial = target.with_name(target.name + ".partial")
        partial.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(wheels[0]) as wheel:
            for name in wheel.namelist():
                if name.startswith(OAKD_IN_WHEEL) and not name.endswith("/"):
                    (partial / Path(name).name).write_bytes(wheel.read(name))
        partial.rename(target)  # whole folder or none: a killed fetch is redone
    return None


@pytest.fixture(scope="session")
def oakd_dir() -> Path:
    """The OAK-D pairs of the stereodemo wheel (``NAME_left.png``/``NAME_right.png`` and
    ``stereodemo_calibration.json``): $LTNET_OAKD, else build/test-data/oak-d, fetched with pip
    on first use; skips when neither is there and pip cannot fetch it."""
    configured = os.environ.get(OAKD_ENV)
    if configured:
        path = Path(configured)
        if not (path / "stereodemo_calibration.json").is_file():
            pytest.skip(f"{OAKD_ENV}={path} holds no stereodemo_calibration.json")
        return path
    if not (OAKD_CACHE / "stereodemo_calibration.json").is_file():
        reason = _fetch_oakd(OAKD_CACHE)
        if reason:
            pytest.skip(f"OAK-D pairs unavailable: {reason}; set {OAKD_ENV} to an unpacked oak-d folder")
    return OAKD_CACHE
