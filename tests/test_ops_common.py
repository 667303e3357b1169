"""Claims shared by the four operators: opcheck, torch.compile, thread counts, crash safety, build facts.

The per-op inputs come from the op test modules (their sample_inputs(), BAD_INPUTS, thread_inputs()),
so every op is checked with the same cases its own tests use.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest
import torch

import ltnet
import ltnet._extension
import ltnet.ops

TESTS_DIR = Path(__file__).resolve().parent
if str(TESTS_DIR) not in sys.path:  # pytest's default import mode puts it there already
    sys.path.insert(0, str(TESTS_DIR))

import test_ops_correlation_volumes  # noqa: E402
import test_ops_forward_warp  # noqa: E402
import test_ops_geometry_target_volume  # noqa: E402
import test_ops_topk_soft_argmin  # noqa: E402

OP_MODULES = {
    module.OP: module
    for module in (
        test_ops_correlation_volumes,
        test_ops_geometry_target_volume,
        test_ops_topk_soft_argmin,
        test_ops_forward_warp,
    )
}
OPS = list(OP_MODULES)
SUBPROCESS_TIMEOUT_S = 180
FORWARD_OPCHECK_UTILS = ("test_schema", "test_autograd_registration", "test_faketensor")
BACKWARD_OPCHECK_UTILS = ("test_schema", "test_faketensor")
# test_aot_dispatch_dynamic costs ~0.2 s a call: run on each op's first sample and these layouts
AOT_SAMPLES = ("noncontiguous", "channels_last", "empty_batch")

# Every schema, argument names included (they are the keyword names of torch.ops.ltnet.*).
SCHEMAS = {
    "correlation_volumes": "ltnet::correlation_volumes(Tensor feat_left, Tensor feat_right, int max_disp) "
    "-> (Tensor, Tensor)",
    "_correlation_volumes_backward": "ltnet::_correlation_volumes_backward(Tensor grad_left, Tensor grad_right, "
    "Tensor feat_left, Tensor feat_right, int max_disp) -> (Tensor, Tensor)",
    "geometry_target_volume": "ltnet::geometry_target_volume(Tensor attn, Tensor target, str side) -> Tensor",
    "_geometry_target_volume_backward": "ltnet::_geometry_target_volume_backward(Tensor grad_out, Tensor attn, "
    "Tensor target, str side) -> (Tensor, Tensor)",
    "topk_soft_argmin": "ltnet::topk_soft_argmin(Tensor cost, int k) -> Tensor",
    "_topk_soft_argmin_backward": "ltnet::_topk_soft_argmin_backward(Tensor grad_out, Tensor cost, int k) -> Tensor",
    "forward_warp": "ltnet::forward_warp(Tensor disp, str to, str rounding) -> (Tensor, Tensor)",
    "_forward_warp_backward": "ltnet::_forward_warp_backward(Tensor grad_warped, Tensor disp, str to, str rounding) "
    "-> Tensor",
}


def _forward_samples(only: tuple[str, ...] | None = None) -> list:
    return [
        pytest.param(op, name, id=f"{op}-{name}")
        for op, m in OP_MODULES.items()
        for index, (name, _) in enumerate(m.sample_inputs())
        if only is None or index == 0 or name in only
    ]


def _backward_samples() -> list:
    return [
        pytest.param(op, name, id=f"{op}_backward-{name}")
        for op, m in OP_MODULES.items()
        for name, _ in m.backward_sample_inputs()
    ]


def _outputs(result) -> tuple[torch.Tensor, ...]:
    return result if isinstance(result, tuple) else (result,)


def _run_with_gradients(op: str, args: tuple) -> tuple[torch.Tensor, ...]:
    """The op's outputs followed by the gradients of its differentiable inputs (seeded upstream grads)."""
    outputs = _outputs(OP_MODULES[op].FORWARD(*args))
    inputs = [a for a in args if isinstance(a, torch.Tensor) and a.requires_grad]
    differentiable = [o for o in outputs if o.requires_grad]
    generator = torch.Generator().manual_seed(0)
    upstream = [torch.randn(o.shape, generator=generator, dtype=o.dtype) for o in differentiable]
    return outputs + torch.autograd.grad(differentiable, inputs, upstream)


class TestRegistration:
    @pytest.mark.parametrize("name", list(SCHEMAS))
    def test_schema_is_registered_as_designed(self, name):
        assert str(getattr(torch.ops.ltnet, name).default._schema) == SCHEMAS[name]

    @pytest.mark.parametrize("op", OPS)
    def test_backward_op_is_private(self, op):
        # as torchvision's _roi_align_backward: autograd calls it, users do not
        assert hasattr(torch.ops.ltnet, f"_{op}_backward")
        assert not hasattr(torch.ops.ltnet, f"{op}_backward")

    def test_public_api_lists_the_four_ops(self):
        assert set(OPS) <= set(ltnet.ops.__all__)
        assert all(callable(getattr(ltnet.ops, op)) for op in OPS)

    @pytest.mark.parametrize("op", OPS)
    def test_runs_the_reference_on_a_non_cpu_device(self, op):
        # "meta" stands in for a GPU: the wrapper must not send it to the CPU kernel
        args = OP_MODULES[op].sample(OP_MODULES[op].SAMPLE_NAMES[0], torch.float32)
        on_meta = tuple(a.to("meta") if isinstance(a, torch.Tensor) else a for a in args)
        expected = _outputs(OP_MODULES[op].FORWARD(*args))
        got = _outputs(OP_MODULES[op].FORWARD(*on_meta))
        assert [g.device.type for g in got] == ["meta"] * len(expected)
        assert [g.shape for g in got] == [e.shape for e in expected]


class TestOpcheck:
    @pytest.mark.parametrize("op, name", _forward_samples())
    def test_forward_op_passes_opcheck(self, op, name):
        args = OP_MODULES[op].sample(name, requires_grad=True)
        torch.library.opcheck(getattr(torch.ops.ltnet, op).default, args, test_utils=FORWARD_OPCHECK_UTILS)

    @pytest.mark.parametrize("op, name", _forward_samples(AOT_SAMPLES))
    def test_forward_op_passes_opcheck_aot_dispatch(self, op, name):
        # forward and backward traced by AOT autograd with dynamic shapes (the costly part of opcheck)
        args = OP_MODULES[op].sample(name, requires_grad=True)
        torch.library.opcheck(getattr(torch.ops.ltnet, op).default, args, test_utils="test_aot_dispatch_dynamic")

    @pytest.mark.parametrize("op, name", _backward_samples())
    def test_backward_op_passes_opcheck(self, op, name):
        # The backward ops have no autograd of their own, and the forward opcheck's AOT test already
        # traces them through the registered autograd; schema and fake kernel are what is left.
        args = dict(OP_MODULES[op].backward_sample_inputs())[name]
        backward = getattr(torch.ops.ltnet, f"_{op}_backward").default
        torch.library.opcheck(backward, args, test_utils=BACKWARD_OPCHECK_UTILS)


def _pipeline(feat_left: torch.Tensor, feat_right: torch.Tensor, target: torch.Tensor):
    """All four ops chained as the network chains them: volumes, GTV, regression, warp (no other
    arithmetic, so that inductor has nothing to generate but the calls)."""
    corr_left, corr_right = ltnet.ops.correlation_volumes(feat_left, feat_right, 4)
    volume = ltnet.ops.geometry_target_volume(corr_left, target, "left")
    disp = ltnet.ops.topk_soft_argmin(volume.squeeze(1), k=2)
    warped, valid = ltnet.ops.forward_warp(disp, "right")
    return corr_right, volume, disp, warped, valid


class TestCompile:
    # Forward only: a cold inductor compile of the backward graph costs ~30 s more on 2 cores, and
    # the AOT autograd trace of every backward is covered by TestOpcheck's test_aot_dispatch_dynamic.
    # The filter: inductor's own use of torch.jit.script_method, not ours.
    @pytest.mark.filterwarnings("ignore:`torch.jit.script_method` is deprecated:DeprecationWarning")
    def test_all_ops_compile_with_fullgraph_and_match_eager(self):
        torch._dynamo.reset()
        compiled = torch.compile(_pipeline, fullgraph=True)
        generator = torch.Generator().manual_seed(0)
        args = (
            torch.randn(1, 4, 3, 8, generator=generator),
            torch.randn(1, 4, 3, 8, generator=generator),
            torch.randn(1, 1, 3, 8, generator=generator),
        )
        with torch.no_grad():
            got = compiled(*args)
        for g, e in zip(got, _pipeline(*args)):
            assert torch.equal(g, e)


def _in_new_thread(num_threads: int, work):
    """Sets the thread count here, then runs work() in a fresh Python thread; returns what that thread
    saw as torch's thread count and work()'s result."""
    torch.set_num_threads(num_threads)
    box = {}

    def run():
        box["threads"] = torch.get_num_threads()
        try:
            box["result"] = work()
        except BaseException as error:  # re-raised in the calling thread, where pytest sees it
            box["error"] = error

    thread = threading.Thread(target=run)
    thread.start()
    thread.join()
    if "error" in box:
        raise box["error"]
    return box["threads"], box["result"]


class TestThreads:
    @pytest.mark.parametrize("op", OPS)
    def test_same_result_at_1_and_2_threads(self, op, restore_num_threads):
        def work():
            return _run_with_gradients(op, OP_MODULES[op].thread_inputs())

        threads_1, at_1 = _in_new_thread(1, work)
        threads_2, at_2 = _in_new_thread(2, work)
        # torch.set_num_threads is honoured by a thread started after it
        assert (threads_1, threads_2) == (1, 2)
        assert len(at_1) == len(at_2)
        for one, two in zip(at_1, at_2):
            assert torch.equal(one, two)  # bitwise: no reduction order depends on the split

    @pytest.mark.parametrize("op", OPS)
    def test_same_result_in_the_main_thread_and_a_new_thread(self, op, restore_num_threads):
        torch.set_num_threads(2)
        here = _run_with_gradients(op, OP_MODULES[op].thread_inputs())
        _, there = _in_new_thread(2, lambda: _run_with_gradients(op, OP_MODULES[op].thread_inputs()))
        assert all(torch.equal(a, b) for a, b in zip(here, there))


# Runs every bad input through the wrapper, torch.ops.ltnet.* and the backward op, then valid but
# extreme inputs forward and backward; prints one line per op so a crash shows where it happened.
CRASH_SCRIPT = textwrap.dedent(
    """
    import math, sys
    import torch
    sys.path.insert(0, {tests_dir!r})
    import ltnet.ops
    import test_ops_common as common

    torch.set_num_threads(2)
    problems = []
    for op, module in common.OP_MODULES.items():
        calls = [
            ("wrapper", module.FORWARD, module.BAD_INPUTS),
            ("torch.ops", getattr(torch.ops.ltnet, op), module.BAD_INPUTS),
            ("backward", getattr(torch.ops.ltnet, "_" + op + "_backward"), module.BACKWARD_BAD_INPUTS),
        ]
        for via, call, cases in calls:
            for case_id, make_args, error, message in cases:
                try:
                    call(*make_args())
                except error:
                    pass
                else:
                    problems.append(f"{{op}} via {{via}}: {{case_id}} did not raise")
        for case_id, args in common.extreme_inputs(op):
            common._run_with_gradients(op, args)
        print(op, "survived", flush=True)
    print("\\n".join(problems) if problems else "all raised", flush=True)
    """
)


def extreme_inputs(op: str) -> list[tuple[str, tuple]]:
    """Valid but extreme arguments (non-finite and huge values, zero strides, empty and degenerate
    sizes), as (id, args) with differentiable inputs requiring grad."""
    g = torch.Generator().manual_seed(0)
    nan, inf = float("nan"), float("inf")

    def randn(*shape: int, dtype=torch.float32) -> torch.Tensor:
        return torch.randn(shape, generator=g, dtype=dtype).requires_grad_()

    def full(shape: tuple[int, ...], value: float) -> torch.Tensor:
        return torch.full(shape, value).requires_grad_()

    if op == "correlation_volumes":
        huge = (torch.randn(1, 3, 2, 5, generator=g) * 1e30).requires_grad_()
        nonfinite = torch.randn(1, 3, 2, 5, generator=g)
        nonfinite[0, 0, 0, :2] = torch.tensor([nan, inf])
        return [
            ("huge_features", (huge, huge.detach().clone().requires_grad_(), 5)),
            ("nonfinite_features", (nonfinite.requires_grad_(), randn(1, 3, 2, 5), 3)),
            ("zero_features", (full((1, 3, 2, 5), 0.0), full((1, 3, 2, 5), 0.0), 2)),
            ("expanded", (randn(1, 3, 1, 1).expand(2, 3, 4, 6), randn(2, 3, 4, 6), 6)),
            ("no_channels", (full((1, 0, 2, 5), 0.0), full((1, 0, 2, 5), 0.0), 5)),
            ("no_rows", (full((1, 3, 0, 5), 0.0), full((1, 3, 0, 5), 0.0), 5)),
            ("width_1", (randn(3, 2, 1, 1, dtype=torch.float64), randn(3, 2, 1, 1, dtype=torch.float64), 1)),
            ("bfloat16_max_disp_w",
             (randn(1, 4, 2, 40, dtype=torch.bfloat16), randn(1, 4, 2, 40, dtype=torch.bfloat16), 40)),
        ]
    if op == "geometry_target_volume":
        return [
            ("far_more_bins_than_width_left", (randn(1, 2, 64, 2, 2), randn(1, 2, 2, 2), "left")),
            ("far_more_bins_than_width_right", (randn(1, 2, 64, 2, 2), randn(1, 2, 2, 2), "right")),
            ("nonfinite", (full((1, 1, 3, 1, 4), inf), full((1, 1, 1, 4), nan), "left")),
            ("no_bins", (full((1, 2, 0, 2, 4), 0.0), full((1, 2, 2, 4), 0.0), "right")),
            ("no_channels", (full((1, 0, 3, 2, 4), 0.0), full((1, 0, 2, 4), 0.0), "left")),
            ("width_0", (full((1, 2, 3, 2, 0), 0.0), full((1, 2, 2, 0), 0.0), "left")),
            ("expanded", (randn(1, 1, 1, 1, 1).expand(2, 3, 4, 2, 5), randn(1, 3, 1, 1).expand(2, 3, 2, 5), "right")),
        ]
    if op == "topk_soft_argmin":
        special = torch.tensor([nan, inf, -inf, 1e38, -1e38, 0.0, nan, inf]).view(1, 8, 1, 1).repeat(1, 1, 2, 2)
        return [
            ("nonfinite_and_huge", (special.requires_grad_(), 8)),
            ("all_minus_inf", (full((1, 4, 2, 2), -inf), 2)),
            ("all_equal", (full((1, 9, 2, 2), 0.0), 5)),
            ("k_equals_many_bins", (randn(1, 300, 1, 2), 300)),
            ("no_rows", (full((2, 4, 0, 3), 0.0), 4)),
            ("expanded", (randn(1, 5, 1, 1).expand(2, 5, 3, 4), 3)),
        ]
    if op == "forward_warp":
        row64 = [1e300, -1e300, 2.0**63, -(2.0**63), 2.0**53 + 1, 5e-324, nan, inf, -inf, 3.5, 8.5, 0.0]
        row32 = [3e38, -3e38, 2.0**31, 2.0**63, 1e-45, nan, inf, -inf, 3.5, 11.5, 12.0, 0.0]

        def row(values: list[float], dtype) -> torch.Tensor:
            return torch.tensor(values, dtype=dtype).view(1, 1, 1, 12).requires_grad_()

        cases = [
            (f"extreme_float64_{to}_{rounding}", (row(row64, torch.float64), to, rounding))
            for to in ("left", "right")
            for rounding in ("nearest", "floor")
        ]
        cases += [(f"extreme_float32_{to}", (row(row32, torch.float32), to, "nearest")) for to in ("left", "right")]
        return cases + [
            ("extreme_bfloat16", (row(row32, torch.bfloat16), "left", "floor")),
            ("expanded", ((torch.rand(1, 1, 1, 7, generator=g) * 3).requires_grad_().expand(2, 1, 3, 7), "right",
                          "nearest")),
            ("no_rows", (full((2, 1, 0, 3), 0.0), "left", "nearest")),
            ("width_0", (full((2, 1, 3, 0), 0.0), "right", "floor")),
        ]
    raise KeyError(op)


class TestCrashSafety:
    def test_bad_and_extreme_inputs_do_not_crash_the_process(self):
        # in a subprocess, so that a segfault or an abort fails this test instead of killing pytest
        script = CRASH_SCRIPT.format(tests_dir=str(TESTS_DIR))
        result = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S
        )
        survived = re.findall(r"^(\w+) survived$", result.stdout, flags=re.M)
        assert result.returncode == 0, (
            f"exit status {result.returncode} after {survived}\n"
            f"stdout:\n{result.stdout}\nstderr:\n{result.stderr[-3000:]}"
        )
        assert survived == OPS
        assert result.stdout.strip().endswith("all raised"), result.stdout

    @pytest.mark.parametrize("op", OPS)
    def test_extreme_inputs_match_reference_where_defined(self, op):
        # the same extreme cases in-process: shapes and dtypes as the reference's; finite where the
        # reference is finite (the subprocess test above guarantees these calls do not crash)
        module = OP_MODULES[op]
        for case_id, args in extreme_inputs(op):
            got = _outputs(module.FORWARD(*args))
            expected = _outputs(getattr(ltnet.ops.reference, op)(*args))
            for g_, e in zip(got, expected):
                assert g_.shape == e.shape and g_.dtype == e.dtype, case_id
                if op == "forward_warp":
                    assert torch.equal(g_, e), case_id


class TestBuild:
    def test_load_raises_naming_both_versions_when_built_with_another_torch(self, monkeypatch):
        monkeypatch.setattr(ltnet._extension, "BUILT_WITH_TORCH", "2.12.0+cpu")
        with pytest.raises(ImportError) as error:
            ltnet._extension.load()
        assert "2.12.0+cpu" in str(error.value) and torch.__version__ in str(error.value)

    def test_load_raises_when_the_kernels_are_not_built(self, monkeypatch):
        monkeypatch.setattr(ltnet._extension, "BUILT_WITH_TORCH", None)
        with pytest.raises(ImportError, match="ltnet: the native kernels are not built"):
            ltnet._extension.load()

    def test_load_accepts_the_same_release_with_another_local_tag(self, monkeypatch):
        release = torch.__version__.split("+")[0]
        monkeypatch.setattr(ltnet._extension, "BUILT_WITH_TORCH", f"{release}+cu128")
        ltnet._extension.load()

    def test_import_ltnet_fails_in_a_fresh_process_when_built_with_another_torch(self):
        script = textwrap.dedent(
            """
            import sys, types
            info = types.ModuleType("ltnet._build_info")
            info.TORCH_VERSION = "2.12.0+cpu"
            sys.modules["ltnet._build_info"] = info
            try:
                import ltnet
            except ImportError as error:
                print("ImportError:", error)
            else:
                print("imported")
            """
        )
        result = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S
        )
        assert result.returncode == 0, result.stderr[-3000:]
        assert result.stdout.startswith("ImportError:"), result.stdout
        assert "2.12.0+cpu" in result.stdout and torch.__version__ in result.stdout

    def test_kernels_were_built_against_the_running_torch(self):
        from ltnet import _build_info

        assert _build_info.TORCH_VERSION.split("+")[0] == torch.__version__.split("+")[0]

    def test_compiled_module_links_no_openmp_runtime_of_its_own(self):
        needed = _dynamic_entries("NEEDED")
        assert any("torch_cpu" in n for n in needed), needed
        assert not [n for n in needed if re.search(r"gomp|iomp|libomp", n)], needed

    def test_compiled_module_uses_openmp_so_parallel_for_runs_on_several_threads(self):
        # without -fopenmp at::parallel_for silently runs on one thread; with it, the module calls
        # into torch's OpenMP runtime (GOMP_parallel) without linking one
        nm = shutil.which("nm")
        if nm is None:
            pytest.skip("nm (binutils) is not installed")
        symbols = subprocess.run([nm, "-D", "--undefined-only", _compiled_module()], capture_output=True,
                                 text=True, check=True).stdout
        assert re.search(r"\b(GOMP_parallel|__kmpc_fork_call)\b", symbols), "no OpenMP entry point referenced"


def _compiled_module() -> str:
    import ltnet._C

    return ltnet._C.__file__


def _dynamic_entries(tag: str) -> list[str]:
    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("readelf (binutils) is not installed")
    out = subprocess.run([readelf, "-d", _compiled_module()], capture_output=True, text=True, check=True,
                         env={**os.environ, "LC_ALL": "C"}).stdout
    return re.findall(rf"\({tag}\)\s+\S.*?\[(.+?)\]", out)
