"""Fixtures of the operator tests: every accepted dtype, the tolerance of a test's dtype, and the
thread count put back after a test that changes it (the cases themselves: tests/op_cases.py)."""

from __future__ import annotations

import pytest
import torch
from op_cases import DTYPES, TOLERANCES, dtype_id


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


@pytest.fixture
def restore_num_threads():
    """Puts torch's intra-op thread count back after a test that changes it."""
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)
