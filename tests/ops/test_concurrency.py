"""Concurrency of the four operators: many Python threads at once, and torch.set_num_threads.

1. The same op called from 8 Python threads at once, each on its own tensors, forward and
   backward, gives bit for bit what serial calls give (every kernel owns its output rows, so
   nothing depends on which thread ran what).
2. torch.set_num_threads changed between calls is honoured: during calls made at N intra-op
   threads, N threads of this process burn CPU (read per thread from /proc/self/task/*/stat),
   and the results do not change.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest
import torch
from op_cases import OPS, outputs_of

import ltnet.ops

PYTHON_THREADS = 8
CALLS_PER_THREAD = 4


def _inputs(op: str, seed: int, scale: int = 1) -> tuple:
    """Differentiable inputs of `op`; scale > 1 makes them big enough to split over threads."""
    g = torch.Generator().manual_seed(seed)
    if op == "correlation_volumes":
        shape = (2, 8, 8 * scale, 32 * scale)
        return torch.randn(shape, generator=g), torch.randn(shape, generator=g), 8 * scale
    if op == "geometry_target_volume":
        attn = torch.randn(2, 4, 8, 4 * scale, 32 * scale, generator=g)
        return attn, torch.randn(2, 4, 4 * scale, 32 * scale, generator=g), "left" if seed % 2 else "right"
    if op == "topk_soft_argmin":
        return torch.randn(2, 16, 8 * scale, 32 * scale, generator=g), 2 + seed % 2
    disp = torch.rand(2 * scale, 1, 8 * scale, 64 * scale, generator=g) * 16
    return disp, "left" if seed % 2 else "right", "nearest" if seed % 3 else "floor"


def _run(op: str, args: tuple) -> list[torch.Tensor]:
    """Outputs and input gradients of one forward + backward call."""
    leaves = tuple(a.detach().requires_grad_() if isinstance(a, torch.Tensor) else a for a in args)
    outputs = outputs_of(getattr(ltnet.ops, op)(*leaves))
    differentiable = [o for o in outputs if o.requires_grad]
    weights = [torch.linspace(-1, 1, o.numel()).view(o.shape) for o in differentiable]
    inputs = [a for a in leaves if isinstance(a, torch.Tensor)]
    grads = torch.autograd.grad(differentiable, inputs, weights)
    return [o.detach() for o in outputs] + list(grads)


class TestPythonThreads:
    @pytest.mark.parametrize("op", OPS)
    def test_same_results_from_8_threads_at_once_as_from_serial_calls(self, op, restore_num_threads):
        torch.set_num_threads(min(2, os.cpu_count() or 1))
        cases = [_inputs(op, seed) for seed in range(PYTHON_THREADS)]
        serial = [_run(op, args) for args in cases]
        barrier = threading.Barrier(PYTHON_THREADS)
        results: list[list[list[torch.Tensor]]] = [[] for _ in cases]
        errors: list[BaseException] = []

        def worker(i: int) -> None:
            try:
                barrier.wait(timeout=60)
                for _ in range(CALLS_PER_THREAD):
                    results[i].append(_run(op, cases[i]))
            except BaseException as error:  # reported below, in the test's thread
                errors.append(error)

        threads = [threading.Thread(target=worker, args=(i,)) for i in range(PYTHON_THREADS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
        assert not any(t.is_alive() for t in threads), "a thread hung"
        assert not errors, errors
        for i, expected in enumerate(serial):
            assert len(results[i]) == CALLS_PER_THREAD
            for got in results[i]:
                assert all(torch.equal(g, e) for g, e in zip(got, expected)), f"thread {i} differs"

    @pytest.mark.parametrize("op", OPS)
    def test_a_bad_call_in_one_thread_does_not_disturb_the_others(self, op):
        # one thread raises (bad argument) while the others compute: the others are unaffected
        good = _inputs(op, 0)
        expected = _run(op, good)
        bad = {
            "correlation_volumes": (good[0], good[1], 10**6),
            "geometry_target_volume": (good[0], good[1], "up"),
            "topk_soft_argmin": (good[0], 0),
            "forward_warp": (good[0], "up", "nearest"),
        }[op]
        outcomes: list[object] = [None] * PYTHON_THREADS
        barrier = threading.Barrier(PYTHON_THREADS)

        def worker(i: int) -> None:
            barrier.wait(timeout=60)
            try:
                outcomes[i] = _run(op, bad if i % 2 else good)
            except (ValueError, TypeError) as error:
                outcomes[i] = error

        threads = [threading.Thread(target=worker, args=(i,)) for i in range(PYTHON_THREADS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
        for i, outcome in enumerate(outcomes):
            if i % 2:
                assert isinstance(outcome, ValueError) and str(outcome).startswith(op), outcome
            else:
                assert all(torch.equal(g, e) for g, e in zip(outcome, expected))


def _cpu_ticks_per_thread() -> dict[int, int]:
    """user + system clock ticks of each thread of this process."""
    ticks = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended meanwhile
            continue
        ticks[int(task.name)] = int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15)
    return ticks


def _busy_threads(work, seconds: float) -> int:
    """How many threads of this process burned a noticeable share of CPU while `work` ran in a loop."""
    before = _cpu_ticks_per_thread()
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        work()
    after = _cpu_ticks_per_thread()
    spent = {tid: after[tid] - before.get(tid, 0) for tid in after}
    busiest = max(spent.values())
    # a worker thread shares the rows evenly; 25 % of the busiest thread leaves room for a busy machine
    return sum(1 for s in spent.values() if s >= max(2, busiest // 4))


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="needs Linux /proc")
@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs 2 cores")
class TestSetNumThreads:
    @pytest.mark.parametrize("op", OPS)
    def test_thread_count_changed_between_calls_is_honoured(self, op, restore_num_threads):
        args = _inputs(op, 1, scale=4)
        many = min(4, os.cpu_count() or 1)
        results, busy = {}, {}
        for n in (many, 1, many):  # down, then up again
            torch.set_num_threads(n)
            results.setdefault(n, _run(op, args))
            busy.setdefault(n, []).append(_busy_threads(lambda: _run(op, args), seconds=0.4))
            assert all(torch.equal(a, b) for a, b in zip(_run(op, args), results[n]))
        assert busy[1] == [1], busy
        assert all(b >= 2 for b in busy[many]), busy
        assert all(torch.equal(a, b) for a, b in zip(results[1], results[many]))
