"""Fixtures of the network tests: the published implementation's golden outputs, and the record
each shipped weights file carries."""

from __future__ import annotations

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def golden_dir(shared_dir: Path) -> Path:
    """shared/reference/golden: a published checkpoint (seed 7, max_disp 64) and its input and
    outputs at 128x256 (``io_128x256.pt``), written by the published code."""
    path = shared_dir / "reference" / "golden"
    if not (path / "io_128x256.pt").is_file():
        pytest.skip(f"golden data not found in {path}")
    return path


@pytest.fixture(scope="session")
def shipped_metadata():
    """model name ("default" or "fast") -> the metadata of its packaged weights file."""
    import ltnet.model.loading
    from ltnet.model.checkpoint import read_checkpoint

    def metadata(model: str) -> dict:
        assert ltnet.model.loading.default_weights_available(model), f"no packaged {model} weights"
        _, meta = read_checkpoint(str(ltnet.model.loading._default_weights(model)))
        return meta

    return metadata
