"""The torch requirement: one minimum (build_support/torch_requirement.py) for the wheel's metadata,
the build's TORCH_TARGET_VERSION, the isolated build's requirement and the import-time check."""

from __future__ import annotations

import importlib.metadata
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "build_support"))
import torch_requirement  # noqa: E402

MINIMUM = torch_requirement.MINIMUM_TORCH


def test_the_wheel_requires_the_minimum_torch_not_one_release():
    deps = torch_requirement.dynamic_metadata({"requires": ["numpy"]}, {})["dependencies"]
    assert deps == [f"torch>={MINIMUM}", "numpy"]


def test_the_installed_distribution_requires_the_minimum_torch():
    requires = importlib.metadata.requires("ltnet") or []
    assert f"torch>={MINIMUM}" in requires, requires
    assert not [r for r in requires if r.startswith("torch==")], requires


def test_the_isolated_build_takes_a_torch_of_at_least_the_minimum():
    tomllib = pytest.importorskip("tomllib")
    build_requires = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    assert f"torch>={MINIMUM}" in build_requires, build_requires


def test_the_build_targets_the_minimum_and_records_it():
    from ltnet import _build_info

    assert _build_info.TORCH_MINIMUM == MINIMUM


@pytest.mark.parametrize(
    "minimum, expected", [("2.10", "0x020a000000000000"), ("2.9", "0x0209000000000000"), ("3.0", "0x0300000000000000")]
)
def test_target_version_is_torch_s_encoding(minimum, expected):
    # torch/csrc/stable/version.h: major in the top byte, minor in the next
    assert torch_requirement.target_version_hex(minimum) == expected


@pytest.mark.parametrize(
    "version, ok",
    [("2.10.0", True), ("2.10.0+cpu", True), ("2.14.1+cu128", True), ("2.15.0a0+git123", True), ("3.0.0", True)]
    + [("2.9.1", False), ("2.1.0", False), ("1.13.1", False)],
)
def test_satisfies_compares_major_and_minor(version, ok):
    assert torch_requirement.satisfies(version, "2.10") is ok
