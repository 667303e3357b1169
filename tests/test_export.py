"""ONNX export (ltnet.export, ``ltnet export``): onnxruntime against PyTorch, dynamic batch.

One export of a small model (64 x 128, max_disp 32) is shared by the onnxruntime tests; it takes
most of this file's time. The model is the golden published checkpoint (random weights,
randomised BN statistics) with the "nearest" warp, on the golden pair reduced to 64 x 128. On
this real pair the two runtimes agree to ~5e-5 px; random-noise inputs are avoided on purpose:
they can put two top-2 candidate costs 1e-9 apart, and a choice flipped by float rounding moves
the output by pixels.
"""

from __future__ import annotations

import argparse

import pytest
import torch
import torch.nn.functional as F
from op_cases import native_ops_available

import ltnet.export
from ltnet.cli import main
from ltnet.export import INPUT_NAMES, OUTPUT_NAMES, export_onnx
from ltnet.model import LTNet
from ltnet.model.loading import load_published

HEIGHT, WIDTH, MAX_DISP = 64, 128, 32
# onnxruntime against the PyTorch model (native ops, BatchNorms unfolded), pixels.
ATOL_PX = 1e-3


# Small cases: one thread runs them faster than two (conftest.one_thread).
pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def golden(shared_dir):
    golden_dir = shared_dir / "reference" / "golden"
    if not (golden_dir / "io_128x256.pt").is_file():
        pytest.skip(f"golden data not found in {golden_dir}")
    io = torch.load(golden_dir / "io_128x256.pt", weights_only=True)
    model = load_published(
        golden_dir / "published_seed7_maxdisp64.pt",
        max_disp=MAX_DISP,
        warp_rounding="nearest",
        reference_ops=not native_ops_available(),
    ).eval()
    # Batch 1: the pair at half size; batch 2: that and the centre crop of the full-size pair.
    half = [F.avg_pool2d(io[side], 2) for side in ("left", "right")]
    crop = [io[side][..., 32:96, 64:192] for side in ("left", "right")]
    pairs = {
        1: tuple(t.contiguous() for t in half),
        2: tuple(torch.cat((a, b)).contiguous() for a, b in zip(half, crop)),
    }
    return model, pairs


@pytest.fixture(scope="module")
def exported(golden, tmp_path_factory):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxscript")
    ort = pytest.importorskip("onnxruntime")
    model, _ = golden
    path = export_onnx(model, tmp_path_factory.mktemp("onnx") / "ltnet.onnx", HEIGHT, WIDTH)
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    return path, session


class TestOnnxRuntime:
    @pytest.mark.parametrize("batch", [1, 2])
    def test_matches_pytorch_within_1e3_px(self, golden, exported, batch):
        model, pairs = golden
        _, session = exported
        left, right = pairs[batch]
        with torch.inference_mode():
            expected = model(left, right)
        (out,) = session.run(list(OUTPUT_NAMES), {"left": left.numpy(), "right": right.numpy()})
        out = torch.from_numpy(out)
        difference = (out - expected).abs().max().item()
        print(f"\nONNX (onnxruntime) vs PyTorch, batch {batch}: max |diff| = {difference:.2e} px")
        assert out.shape == (batch, 1, HEIGHT, WIDTH)
        torch.testing.assert_close(out, expected, atol=ATOL_PX, rtol=0)

    def test_graph_has_standard_ops_only_and_a_dynamic_batch(self, exported):
        import onnx

        path, _ = exported
        graph_model = onnx.load(str(path))
        onnx.checker.check_model(graph_model)
        assert {entry.domain for entry in graph_model.opset_import} <= {"", "ai.onnx"}
        assert {node.domain for node in graph_model.graph.node} <= {"", "ai.onnx"}
        assert not graph_model.functions
        ops = {node.op_type for node in graph_model.graph.node}
        assert "BatchNormalization" not in ops  # folded before the export
        assert {"Conv", "ScatterElements", "GridSample"} <= ops
        values = {v.name: v for v in list(graph_model.graph.input) + list(graph_model.graph.output)}
        assert set(values) == set(INPUT_NAMES) | set(OUTPUT_NAMES)
        for name, channels in (("left", 3), ("right", 3), ("disparity", 1)):
            dims = values[name].type.tensor_type.shape.dim
            assert dims[0].dim_param, f"{name}: batch axis is not dynamic"
            assert [d.dim_value for d in dims[1:]] == [channels, HEIGHT, WIDTH], name

    def test_callers_model_is_unchanged(self, golden, exported):
        model, _ = golden
        assert model.reference_ops == (not native_ops_available())
        assert not model.training and isinstance(model.hourglass_fusion.conv1[0].bn, torch.nn.BatchNorm3d)


class TestArguments:
    @pytest.mark.parametrize(
        "kwargs, error, match",
        [
            ({"height": 65}, ValueError, "height must be a positive multiple of 32, got 65"),
            ({"width": 0}, ValueError, "width must be a positive multiple of 32, got 0"),
            ({"width": 32}, ValueError, r"width \(32\) must be at least the model's max_disp \(64\)"),
            ({"height": 64.0}, TypeError, "height must be an int, got float"),
            ({"opset": 17}, ValueError, "opset must be an int >= 18"),
        ],
    )
    def test_raises_naming_the_argument(self, tmp_path, kwargs, error, match):
        arguments = {"height": 64, "width": 128, **kwargs}
        with pytest.raises(error, match=match):
            export_onnx(LTNet(max_disp=64), tmp_path / "x.onnx", **arguments)
        assert not (tmp_path / "x.onnx").exists()

    def test_raises_for_a_model_without_reference_ops(self, tmp_path):
        with pytest.raises(TypeError, match="model must be an LTNet"):
            export_onnx(torch.nn.Conv2d(3, 1, 1), tmp_path / "x.onnx", 64, 128)


class TestCommand:
    def test_export_passes_its_options_to_export_onnx(self, tmp_path, monkeypatch, capsys, default_weights_caveat):
        calls = []

        def fake_export(model, path, height, width, opset):
            calls.append((model, path, height, width, opset))
            path.write_bytes(b"onnx")
            return path

        monkeypatch.setattr(ltnet.export, "export_onnx", fake_export)
        out = tmp_path / "m.onnx"
        code = main(["export", "--onnx", str(out), "--height", "64", "--width", "128", "--max-disp", "32"])
        assert code == 0
        ((model, path, height, width, opset),) = calls
        assert isinstance(model, LTNet) and model.max_disp == 32 and not model.training
        assert (path, height, width, opset) == (out, 64, 128, ltnet.export.DEFAULT_OPSET)
        captured = capsys.readouterr()
        assert f"wrote {out}" in captured.out and "(B, 3, 64, 128)" in captured.out
        # The default weights' caveat (preliminary weights, or none shipped) is one warning line;
        # plain trained weights print none.
        caveat = default_weights_caveat("export")
        if caveat is None:
            assert "warning:" not in captured.err
        else:
            assert caveat in captured.err and captured.err.count("warning:") == 1

    def test_bad_size_exits_2_naming_it(self, tmp_path, capsys):
        code = main(["export", "--onnx", str(tmp_path / "m.onnx"), "--height", "100", "--max-disp", "32"])
        assert code == 2
        assert "ltnet export: error: export_onnx: height must be a positive multiple of 32, got 100" in (
            capsys.readouterr().err
        )

    def test_is_registered(self):
        from ltnet.cli import build_parser

        args = build_parser().parse_args(["export", "--onnx", "m.onnx"])
        assert isinstance(args, argparse.Namespace) and callable(args.handler)
        assert (args.height, args.width, args.max_disp, args.opset) == (480, 640, 192, None)


def test_fast_model_exports_and_onnxruntime_gives_its_disparities(tmp_path):
    """`ltnet export --model fast` runs export_onnx on a FastLTNet; with the refinement (its warp is
    two gathers and a lerp, standard ONNX ops) the graph computes what PyTorch does."""
    pytest.importorskip("onnx")
    pytest.importorskip("onnxscript")
    ort = pytest.importorskip("onnxruntime")
    from ltnet.model.fast import FastLTNet

    torch.manual_seed(0)
    model = FastLTNet(max_disp=64, features="plain", refine_channels=8)
    with torch.no_grad():
        model.train()(torch.randn(1, 3, HEIGHT, WIDTH), torch.randn(1, 3, HEIGHT, WIDTH))  # BN statistics
        model.refine.residual.weight.normal_(std=0.3)  # a refinement that changes the disparity
    model.eval()
    path = export_onnx(model, tmp_path / "fast.onnx", HEIGHT, WIDTH)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    g = torch.Generator().manual_seed(1)
    left, right = torch.randn(2, 3, HEIGHT, WIDTH, generator=g), torch.randn(2, 3, HEIGHT, WIDTH, generator=g)
    with torch.inference_mode():
        expected = model(left, right)
    (out,) = session.run(list(OUTPUT_NAMES), {"left": left.numpy(), "right": right.numpy()})
    torch.testing.assert_close(torch.from_numpy(out), expected, atol=ATOL_PX, rtol=0)
