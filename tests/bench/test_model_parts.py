"""bench.model's time per part of the fast network: every part it has, the refinement included
when there is one, and the rest as "operators and glue"."""

from __future__ import annotations

import pytest
import torch

from bench.model import FAST_PARTS, fast_part_times
from ltnet.model.fast import FastLTNet


@pytest.mark.parametrize("refine_channels", [0, 8])
def test_parts_are_the_networks_own_and_add_up_to_the_total(refine_channels):
    torch.manual_seed(0)
    network = FastLTNet(max_disp=32, features="plain", refine_channels=refine_channels, reference_ops=True).eval()
    left, right = torch.randn(1, 3, 64, 128), torch.randn(1, 3, 64, 128)
    parts = fast_part_times(network, left, right, min_time=0.0)
    expected = [name for name in FAST_PARTS if name != "refine" or refine_channels]
    assert list(parts) == [*expected, "total", "operators and glue"]
    assert all(parts[name] > 0 for name in expected)
    # "operators and glue": the total less what the hooks on the parts see.
    assert parts["operators and glue"] == pytest.approx(parts["total"] - sum(parts[name] for name in expected))
