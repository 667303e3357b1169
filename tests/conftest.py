"""Shared fixtures for the ltnet test suite: the shared data folder, dtypes and their tolerances
(the dtypes and tolerances themselves live in op_cases.py, with the operator test cases)."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import pytest
import torch
from op_cases import DTYPES, FULL_PRECISION_DTYPES, TOLERANCES, dtype_id

SHARED_ENV = "LTNET_SHARED"


def pytest_configure(config):
    config.addinivalue_line("markers", "bf16_inference: runs bf16 inference (skipped where oneDNN cannot run it)")
    config.addinivalue_line(
        "markers", "bf16_training: backpropagates under bf16 autocast (skipped where that does not run)"
    )


def bf16_inference_skip_reason() -> str | None:
    """Why a ``bf16_inference`` test cannot run here, or None: what
    :func:`ltnet.precision.bf16_inference_supported` says, under the oneDNN cap in force
    (``ONEDNN_MAX_CPU_ISA``, as ``make test-isa`` sets it), not only the CPU's flags."""
    import ltnet.precision

    if ltnet.precision.bf16_inference_supported():
        return None
    cap = ltnet.precision.onednn_isa_cap()
    if cap is not None:
        return f"bf16 inference: ONEDNN_MAX_CPU_ISA={cap} keeps oneDNN below AVX512_CORE (oneDNN refuses it)"
    return "bf16 inference: this CPU has neither AVX512 BW/VL/DQ nor AVX-NE-CONVERT (oneDNN refuses it)"


@functools.cache
def bf16_training_skip_reason() -> str | None:
    """Why a ``bf16_training`` test cannot run here, or None: one convolution's forward and
    backward under CPU bf16 autocast, tried. It runs wherever bf16 inference does and, emulated,
    on AVX2-only CPUs too; oneDNN builds that run bf16 forward only (AVX2-VNNI-2 CPUs in some
    torch releases) raise, and so would a cap that oneDNN and torch disagree about."""
    try:
        conv = torch.nn.Conv2d(3, 4, 3)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = conv(torch.rand(1, 3, 8, 8))
        out.float().sum().backward()
    except RuntimeError as error:
        return f"bf16 training: bf16 autocast's backward does not run here ({error})"
    if out.dtype != torch.bfloat16:
        return "bf16 training: CPU autocast does not run convolutions in bfloat16 here"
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


@pytest.fixture(params=DTYPES, ids=dtype_id)
def any_dtype(request) -> torch.dtype:
    """Every accepted dtype, bfloat16 included."""
    return request.param


@pytest.fixture
def tol(request) -> dict:
    """assert_close keyword arguments for the test's `dtype` or `any_dtype` parameter."""
    for name in ("dtype", "any_dtype"):
        if name in request.fixturenames:
            return TOLERANCES[request.getfixturevalue(name)]
    return TOLERANCES[torch.float64]


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for every test of a module (``pytestmark = pytest.mark.usefixtures("one_thread")``)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def restore_num_threads():
    """Puts torch's intra-op thread count back after a test that changes it."""
    before = torch.get_num_threads()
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
