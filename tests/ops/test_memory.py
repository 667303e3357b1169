"""Memory of the four operators: no growth over many calls, documented peaks, and the limit.

1. Forward + backward of a small case 1,000 times (after a warm-up) leaves the resident set size
   (/proc/self/statm) within RSS_SLACK_BYTES of where it started.
2. The peak that ltnet.ops._limits estimates for each op (the formulas of docs/reliability.md)
   is what the kernel's tensors really take (read with torch.profiler's memory events), for
   contiguous and strided inputs.
3. A call whose estimate exceeds the limit (ltnet.ops._limits.set_memory_limit or
   LTNET_MAX_OP_BYTES) raises a MemoryError naming the op, the bytes and the limit, before any
   allocation; by default the limit is the machine's RAM, so an impossible volume fails at once.
"""

from __future__ import annotations

import gc
import os
import re
import subprocess
import sys

import pytest
import torch
from op_cases import DTYPES, OPS, outputs_of

import ltnet.ops
from ltnet.ops import _limits

try:
    from ltnet._build_info import SANITIZE
except ImportError:
    SANITIZE = "OFF"

ITERATIONS = 1000
WARM_UP = 100
RSS_SLACK_BYTES = 5 * 1024 * 1024
ESTIMATES = {op: getattr(_limits, f"{op}_bytes") for op in OPS}


def _rss_bytes() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _small_inputs(op: str, layout: str = "contiguous") -> tuple:
    g = torch.Generator().manual_seed(0)

    def lay(t: torch.Tensor) -> torch.Tensor:
        if layout == "contiguous":
            return t
        if layout == "permuted":  # same values, last two dims swapped in memory
            return t.transpose(-1, -2).contiguous().transpose(-1, -2)
        return t.narrow(1, 0, 1).expand(t.shape) if t.shape[1] > 1 else t.narrow(-2, 0, 1).expand(t.shape)

    if op == "correlation_volumes":
        return lay(torch.randn(2, 8, 6, 24, generator=g)), lay(torch.randn(2, 8, 6, 24, generator=g)), 6
    if op == "geometry_target_volume":
        return lay(torch.randn(2, 4, 6, 6, 24, generator=g)), lay(torch.randn(2, 4, 6, 24, generator=g)), "left"
    if op == "topk_soft_argmin":
        return lay(torch.randn(2, 12, 6, 24, generator=g)), 2
    return lay(torch.rand(2, 1, 6, 24, generator=g) * 8), "right", "nearest"


def _forward_backward(op: str, args: tuple) -> None:
    leaves = tuple(a.detach().requires_grad_() if isinstance(a, torch.Tensor) else a for a in args)
    outputs = outputs_of(getattr(ltnet.ops, op)(*leaves))
    sum(o.sum() for o in outputs if o.requires_grad).backward()


class TestNoGrowth:
    @pytest.mark.skipif(SANITIZE == "ON", reason="AddressSanitizer's quarantine holds freed memory on purpose")
    @pytest.mark.parametrize("op", OPS)
    def test_forward_backward_loop_does_not_grow_resident_memory(self, op):
        args = _small_inputs(op)
        for _ in range(WARM_UP):
            _forward_backward(op, args)
        gc.collect()
        before = _rss_bytes()
        for _ in range(ITERATIONS):
            _forward_backward(op, args)
        gc.collect()
        grown = _rss_bytes() - before
        assert grown < RSS_SLACK_BYTES, f"{op}: resident memory grew by {grown} bytes over {ITERATIONS} calls"


def _peak_tensor_bytes(call) -> int:
    """Peak of the bytes held by tensors allocated during call() (torch.profiler memory events)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        result = call()  # noqa: F841  (kept alive: the outputs count until the end)
    try:
        events = prof.profiler.kineto_results.events()
        memory = sorted((e.start_ns(), e.nbytes()) for e in events if e.name() == "[memory]")
    except AttributeError:  # the profiler's private layout changed
        pytest.skip("torch.profiler memory events are not readable with this torch")
    held = peak = 0
    for _, nbytes in memory:
        held += nbytes
        peak = max(peak, held)
    return peak


class TestDocumentedPeak:
    @pytest.mark.parametrize("layout", ["contiguous", "permuted", "expanded"])
    @pytest.mark.parametrize("dtype", DTYPES, ids=str)
    @pytest.mark.parametrize("op", OPS)
    def test_estimate_is_the_peak_of_the_kernels_tensors(self, op, dtype, layout):
        args = tuple(a.to(dtype) if isinstance(a, torch.Tensor) else a for a in _small_inputs(op, layout))
        measured = _peak_tensor_bytes(lambda: getattr(torch.ops.ltnet, op)(*args))
        assert measured == ESTIMATES[op](*args, row_buffers=False)

    @pytest.mark.parametrize("op", OPS)
    def test_row_buffers_are_counted_per_thread(self, op, monkeypatch):
        args = _small_inputs(op)
        monkeypatch.setattr(torch, "get_num_threads", lambda: 1)
        one = ESTIMATES[op](*args) - ESTIMATES[op](*args, row_buffers=False)
        monkeypatch.setattr(torch, "get_num_threads", lambda: 3)
        three = ESTIMATES[op](*args) - ESTIMATES[op](*args, row_buffers=False)
        assert three == 3 * one and (one > 0) == (op != "geometry_target_volume")

    def test_correlation_volumes_estimate_formula(self):
        # docs/reliability.md: 2 B D H W s + tasks x (2 C W + 2 W) a
        left = torch.ones(2, 8, 6, 24)
        threads = torch.get_num_threads()
        assert (
            _limits.correlation_volumes_bytes(left, left, 6)
            == 2 * 2 * 6 * 6 * 24 * 4 + min(threads, 12) * (2 * 8 * 24 + 2 * 24) * 4
        )


class TestLimit:
    @pytest.mark.parametrize("op", OPS)
    def test_raises_memory_error_naming_op_bytes_and_limit(self, op):
        args = _small_inputs(op)
        nbytes = ESTIMATES[op](*args)
        with _limits.memory_limit(nbytes - 1):
            with pytest.raises(MemoryError) as error:
                getattr(ltnet.ops, op)(*args)
        message = str(error.value)
        assert isinstance(error.value, _limits.OpMemoryLimitError)
        assert message.startswith(f"{op}: ") and f"{nbytes} bytes" in message and f"{nbytes - 1} bytes" in message
        assert _limits.ENV_VAR in message

    @pytest.mark.parametrize("op", OPS)
    def test_a_call_at_the_limit_runs(self, op):
        args = _small_inputs(op)
        with _limits.memory_limit(ESTIMATES[op](*args)):
            getattr(ltnet.ops, op)(*args)

    def test_default_limit_is_the_machines_memory(self, monkeypatch):
        monkeypatch.delenv(_limits.ENV_VAR, raising=False)
        assert _limits._initial_limit() == _limits.physical_memory_bytes()

    def test_impossible_volume_fails_at_once_with_the_default_limit(self):
        # 8 TiB of output from a zero-stride input of a few bytes; checked before any allocation
        feature = torch.ones(1, 1, 1, 1).expand(1, 1, 1, 2**20)
        with _limits.memory_limit(_limits.physical_memory_bytes()):
            with pytest.raises(MemoryError, match=r"correlation_volumes: this call would allocate 8796\d+ bytes"):
                ltnet.ops.correlation_volumes(feature, feature, 2**20)

    def test_strided_input_copies_count(self):
        attn = torch.ones(1, 1, 1, 1, 1).expand(1, 64, 64, 64, 64)  # 16 Mi elements, 1 stored
        target = torch.ones(1, 64, 64, 64)
        contiguous = _limits.geometry_target_volume_bytes(attn.contiguous(), target, "left")
        assert _limits.geometry_target_volume_bytes(attn, target, "left") == 2 * contiguous

    def test_none_turns_the_check_off(self):
        args = _small_inputs("topk_soft_argmin")
        with _limits.memory_limit(None):
            assert _limits.get_memory_limit() is None
            ltnet.ops.topk_soft_argmin(*args)

    @pytest.mark.parametrize("bad", [0, -5, 1.5, "1G", True])
    def test_set_memory_limit_rejects_what_is_not_a_positive_int(self, bad):
        with pytest.raises(ValueError, match="set_memory_limit: nbytes must be a positive int or None"):
            _limits.set_memory_limit(bad)

    @pytest.mark.parametrize(
        "text, nbytes",
        [
            ("1048576", 2**20),
            ("512K", 512 * 2**10),
            ("64m", 64 * 2**20),
            ("2G", 2 * 2**30),
            ("1.5GiB", 3 * 2**29),
            ("1TB", 2**40),
            (" 3 M ", 3 * 2**20),
            ("none", None),
            ("off", None),
            ("0", None),
            ("", None),
        ],
    )
    def test_parse_limit(self, text, nbytes):
        assert _limits.parse_limit(text) == nbytes

    @pytest.mark.parametrize("text", ["-1", "lots", "2X", "1e9", "G"])
    def test_parse_limit_rejects_other_text(self, text):
        with pytest.raises(ValueError, match=re.escape(_limits.ENV_VAR)):
            _limits.parse_limit(text)

    def test_environment_variable_sets_the_limit_at_import(self):
        script = (
            "import torch, ltnet.ops\n"
            "from ltnet.ops import _limits\n"
            "print(_limits.get_memory_limit())\n"
            "try:\n"
            "    ltnet.ops.topk_soft_argmin(torch.ones(1, 4, 16, 16), 2)\n"  # 1 KiB of output + row buffers
            "except MemoryError as error:\n"
            "    print(type(error).__name__, error)\n"
        )
        env = dict(os.environ, **{_limits.ENV_VAR: "1K"})
        result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=120)
        assert result.returncode == 0, result.stderr[-3000:]
        lines = result.stdout.strip().splitlines()
        assert lines[0] == "1024"
        assert lines[1].startswith("OpMemoryLimitError topk_soft_argmin: this call would allocate")
