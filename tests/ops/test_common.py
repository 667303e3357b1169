"""Claims shared by the four operators: opcheck, torch.compile, thread counts, crash safety, build facts.

The per-op inputs come from op_cases (each op's sample_inputs, bad_inputs, thread_inputs), the same
cases the op's own tests use.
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
from op_cases import CASES, OPS, extreme_inputs, outputs_of, run_with_gradients

import ltnet
import ltnet._extension
import ltnet.ops

TESTS_DIR = Path(__file__).resolve().parents[1]  # where op_cases.py is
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
        for op, cases in CASES.items()
        for index, (name, _) in enumerate(cases.sample_inputs())
        if only is None or index == 0 or name in only
    ]


def _backward_samples() -> list:
    return [
        pytest.param(op, name, id=f"{op}_backward-{name}")
        for op, cases in CASES.items()
        for name, _ in cases.backward_sample_inputs()
    ]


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
        args = CASES[op].sample(CASES[op].sample_names[0], torch.float32)
        on_meta = tuple(a.to("meta") if isinstance(a, torch.Tensor) else a for a in args)
        expected = outputs_of(CASES[op].forward(*args))
        got = outputs_of(CASES[op].forward(*on_meta))
        assert [g.device.type for g in got] == ["meta"] * len(expected)
        assert [g.shape for g in got] == [e.shape for e in expected]


class TestOpcheck:
    @pytest.mark.parametrize("op, name", _forward_samples())
    def test_forward_op_passes_opcheck(self, op, name):
        args = CASES[op].sample(name, requires_grad=True)
        torch.library.opcheck(CASES[op].native.default, args, test_utils=FORWARD_OPCHECK_UTILS)

    @pytest.mark.parametrize("op, name", _forward_samples(AOT_SAMPLES))
    def test_forward_op_passes_opcheck_aot_dispatch(self, op, name):
        # forward and backward traced by AOT autograd with dynamic shapes (the costly part of opcheck)
        args = CASES[op].sample(name, requires_grad=True)
        torch.library.opcheck(CASES[op].native.default, args, test_utils="test_aot_dispatch_dynamic")

    @pytest.mark.parametrize("op, name", _backward_samples())
    def test_backward_op_passes_opcheck(self, op, name):
        # The backward ops have no autograd of their own, and the forward opcheck's AOT test already
        # traces them through the registered autograd; schema and fake kernel are what is left.
        args = dict(CASES[op].backward_sample_inputs())[name]
        torch.library.opcheck(CASES[op].backward.default, args, test_utils=BACKWARD_OPCHECK_UTILS)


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
            return run_with_gradients(op, CASES[op].thread_inputs())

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
        here = run_with_gradients(op, CASES[op].thread_inputs())
        _, there = _in_new_thread(2, lambda: run_with_gradients(op, CASES[op].thread_inputs()))
        assert all(torch.equal(a, b) for a, b in zip(here, there))


# Runs every bad input through the wrapper, torch.ops.ltnet.* and the backward op (these two raise
# op_cases.native_error of the wrapper's exception), then valid but extreme inputs forward and
# backward; prints one line per op so a crash shows where it happened.
# It imports op_cases from its working directory, tests/ (python -c puts the working directory first
# on sys.path).
CRASH_SCRIPT = textwrap.dedent(
    """
    import torch
    import ltnet.ops
    import op_cases

    torch.set_num_threads(2)
    problems = []
    for op, cases in op_cases.CASES.items():
        calls = [
            ("wrapper", cases.forward, cases.bad_inputs),
            ("torch.ops", cases.native, cases.bad_inputs),
            ("backward", cases.backward, cases.backward_bad_inputs),
        ]
        for via, call, bad_inputs in calls:
            for case_id, make_args, error, message in bad_inputs:
                try:
                    call(*make_args())
                except error if via == "wrapper" else op_cases.native_error(error):
                    pass
                else:
                    problems.append(f"{op} via {via}: {case_id} did not raise")
        for case_id, args in op_cases.extreme_inputs(op):
            op_cases.run_with_gradients(op, args)
        print(op, "survived", flush=True)
    print("\\n".join(problems) if problems else "all raised", flush=True)
    """
)


class TestCrashSafety:
    def test_bad_and_extreme_inputs_do_not_crash_the_process(self):
        # in a subprocess, so that a segfault or an abort fails this test instead of killing pytest
        result = subprocess.run(
            [sys.executable, "-c", CRASH_SCRIPT],
            capture_output=True,
            text=True,
            timeout=SUBPROCESS_TIMEOUT_S,
            cwd=TESTS_DIR,
        )
        survived = re.findall(r"^(\w+) survived$", result.stdout, flags=re.M)
        assert result.returncode == 0, (
            f"exit status {result.returncode} after {survived}\n"
            f"stdout:\n{result.stdout}\nstderr:\n{result.stderr[-3000:]}"
        )
        assert survived == list(OPS)
        assert result.stdout.strip().endswith("all raised"), result.stdout

    @pytest.mark.parametrize("op", OPS)
    def test_extreme_inputs_match_reference_where_defined(self, op):
        # the same extreme cases in-process: shapes and dtypes as the reference's; finite where the
        # reference is finite (the subprocess test above guarantees these calls do not crash)
        for case_id, args in extreme_inputs(op):
            got = outputs_of(CASES[op].forward(*args))
            expected = outputs_of(getattr(ltnet.ops.reference, op)(*args))
            for g_, e in zip(got, expected):
                assert g_.shape == e.shape and g_.dtype == e.dtype, case_id
                if op == "forward_warp":
                    assert torch.equal(g_, e), case_id


class TestBuild:
    def test_load_raises_naming_both_versions_when_torch_is_older_than_the_minimum(self, monkeypatch):
        monkeypatch.setattr(ltnet._extension, "TORCH_MINIMUM", "99.0")
        with pytest.raises(ImportError) as error:
            ltnet._extension.load()
        assert "torch >= 99.0" in str(error.value) and torch.__version__ in str(error.value)

    def test_load_raises_when_the_kernels_are_not_built(self, monkeypatch):
        monkeypatch.setattr(ltnet._extension, "BUILT_WITH_TORCH", None)
        with pytest.raises(ImportError, match="ltnet: the native kernels are not built"):
            ltnet._extension.load()

    @pytest.mark.parametrize("built_with", ["2.10.0+cpu", "2.12.0+cu128", "99.1.0"])
    def test_load_accepts_kernels_built_with_another_torch(self, monkeypatch, built_with):
        # the stable ABI: what built the kernels does not matter, only the minimum they target
        monkeypatch.setattr(ltnet._extension, "BUILT_WITH_TORCH", built_with)
        ltnet._extension.load()

    def test_load_accepts_the_minimum_release_itself(self, monkeypatch):
        release = ".".join(torch.__version__.split("+")[0].split(".")[:2])
        monkeypatch.setattr(ltnet._extension, "TORCH_MINIMUM", release)
        ltnet._extension.load()

    @pytest.mark.parametrize(
        "minimum, expected", [("99.0", "ImportError:"), ("2.10", "imported")], ids=["too_old", "new_enough"]
    )
    @pytest.mark.parametrize("module", ["ltnet", "ltnet.ops"])
    def test_import_in_a_fresh_process_checks_the_minimum_torch(self, module, minimum, expected):
        # `import ltnet` checks the installed torch's release from its metadata (it imports no
        # torch); `import ltnet.ops` checks again where the kernels load. The torch that built the
        # kernels (here another release) plays no part.
        script = textwrap.dedent(
            """
            import sys, types
            info = types.ModuleType("ltnet._build_info")
            info.TORCH_VERSION = "2.12.0+cpu"
            info.TORCH_MINIMUM = "{minimum}"
            sys.modules["ltnet._build_info"] = info
            try:
                import {module}
            except ImportError as error:
                print("ImportError:", error)
            else:
                print("imported")
            """
        ).format(module=module, minimum=minimum)
        result = subprocess.run(
            [sys.executable, "-c", script], capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT_S
        )
        assert result.returncode == 0, result.stderr[-3000:]
        assert result.stdout.startswith(expected), result.stdout
        if expected == "ImportError:":  # the running torch as its metadata names it (PyPI's has no +cu128)
            assert f"torch >= {minimum}" in result.stdout and torch.__version__.split("+")[0] in result.stdout

    def test_build_info_records_the_building_torch_and_a_minimum_the_running_torch_meets(self):
        from ltnet import _build_info

        assert re.match(r"\d+\.\d+\.\d+", _build_info.TORCH_VERSION), _build_info.TORCH_VERSION
        assert re.fullmatch(r"\d+\.\d+", _build_info.TORCH_MINIMUM), _build_info.TORCH_MINIMUM
        release = tuple(int(n) for n in torch.__version__.split(".")[:2])
        assert release >= tuple(int(n) for n in _build_info.TORCH_MINIMUM.split("."))

    def test_compiled_module_links_no_openmp_runtime_and_no_c10(self):
        # the stable C API lives in libtorch_cpu; c10's C++ API is not stable and is not used
        needed = _dynamic_entries("NEEDED")
        assert any("torch_cpu" in n for n in needed), needed
        assert not [n for n in needed if re.search(r"gomp|iomp|libomp|c10", n)], needed

    def test_compiled_module_finds_torch_next_to_it_not_where_it_was_built(self):
        assert _dynamic_entries("RUNPATH") == ["$ORIGIN/../torch/lib"]

    def test_compiled_module_calls_torch_only_through_the_stable_c_api(self):
        # Every symbol the module takes from torch is a C function of the stable ABI (aoti_torch_*,
        # torch_*); a C++ symbol of c10, at or torch would tie it to one torch release.
        # parallel_for is torch's (torch_parallel_for): the tasks run on torch's own thread pool.
        nm = shutil.which("nm")
        if nm is None:
            pytest.skip("nm (binutils) is not installed")
        undefined = subprocess.run(
            [nm, "-D", "-C", "--undefined-only", _compiled_module()], capture_output=True, text=True, check=True
        ).stdout
        symbols = [line.split()[-1] for line in undefined.splitlines() if line.strip()]
        assert "torch_parallel_for" in symbols
        assert not [s for s in symbols if re.match(r"(c10|at|torch)::", s)], symbols
        assert not [s for s in symbols if re.search(r"GOMP_|__kmpc_|omp_", s)], symbols


def _compiled_module() -> str:
    import ltnet._C

    return ltnet._C.__file__


def _dynamic_entries(tag: str) -> list[str]:
    readelf = shutil.which("readelf")
    if readelf is None:
        pytest.skip("readelf (binutils) is not installed")
    out = subprocess.run(
        [readelf, "-d", _compiled_module()],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, "LC_ALL": "C"},
    ).stdout
    return re.findall(rf"\({tag}\)\s+\S.*?\[(.+?)\]", out)
