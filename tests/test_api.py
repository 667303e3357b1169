"""The public surface: ``ltnet.__all__`` (and ``ltnet.io`` / ``ltnet.model``'s), each name being
the object its defining module holds, and what importing the package and the CLI costs.

The names are listed here on purpose: a name added, moved or removed fails this test until the
list is changed with it (and the README with them).
"""

from __future__ import annotations

import importlib
import inspect
import subprocess
import sys
import textwrap

import pytest

import ltnet
import ltnet.io
import ltnet.model

# name -> the module that defines it (a function's or class's __module__)
TOP_LEVEL = {
    "StereoMatcher": "ltnet.inference",
    "predict_folder": "ltnet.predict",
    "runtime_info": "ltnet.info",
    "check_pair_order": "ltnet.pair_order",
    "SwappedPairWarning": "ltnet.pair_order",
    "read_pair": "ltnet.io.pairs",
    "pair_folders": "ltnet.io.pairs",
    "find_pairs": "ltnet.io.pairs",
    "read_pair_list": "ltnet.io.pairs",
    "Calibration": "ltnet.io.calibration",
    "read_calibration": "ltnet.io.calibration",
    "depth_from_disparity": "ltnet.io.calibration",
    "write_outputs": "ltnet.io.outputs",
    "predict_video": "ltnet.io.video",
    "load_demo_pair": "ltnet.io.demo",
    "LTNet": "ltnet.model.ltnet",
    "load_model": "ltnet.model.loading",
    "default_weights_available": "ltnet.model.loading",
    "NoDefaultWeightsWarning": "ltnet.model.loading",
    "PreliminaryWeightsWarning": "ltnet.model.loading",
    "optimize_for_inference": "ltnet.model.optimize",
    "adapt_to_folder": "ltnet.train.adapt_folder",
    "adapt_to_pair": "ltnet.adapt",
    "disparity_metrics": "ltnet.metrics",
    "colorize_disparity": "ltnet.visualize",
    "export_onnx": "ltnet.export",
}
SUBMODULES = (
    "ops",
    "model",
    "data",
    "train",
    "inference",
    "predict",
    "io",
    "info",
    "metrics",
    "visualize",
    "export",
    "cli",
)
IO_NAMES = {
    "ltnet.io.pairs": (
        "IMAGE_SUFFIXES",
        "ImagePair",
        "UnpairedImageWarning",
        "read_pair",
        "pair_folders",
        "find_pairs",
        "read_pair_list",
        "check_pairs",
    ),
    "ltnet.io.calibration": (
        "Calibration",
        "CalibrationFormat",
        "CALIBRATION_FORMATS",
        "read_calibration",
        "depth_from_disparity",
        "point_cloud_from_depth",
    ),
    "ltnet.data.formats": ("read_middlebury_calib",),
    "ltnet.io.outputs": (
        "OutputKind",
        "OUTPUT_KINDS",
        "WrittenOutputs",
        "DEFAULT_OUTPUTS",
        "DEPTH_SUFFIXES",
        "check_outputs",
        "check_writable",
        "output_paths",
        "write_npy",
        "write_depth",
        "write_point_cloud",
        "write_confidence_png",
        "needs_confidence",
        "check_min_confidence",
        "write_outputs",
    ),
    "ltnet.io.video": ("VideoResult", "video_frames", "predict_video"),
    "ltnet.io.demo": ("MOTORCYCLE_CALIBRATION", "load_demo_pair"),
    "ltnet.io.atomic": ("atomic_write", "remove_partial_files"),
}


def _defined_in(value) -> str | None:
    """The module a function or class is defined in; None for other values (constants)."""
    return value.__module__ if inspect.isfunction(value) or inspect.isclass(value) else None


class TestTopLevel:
    def test_all_lists_the_version_the_names_and_the_submodules(self):
        assert ltnet.__all__ == ["__version__", *TOP_LEVEL, *SUBMODULES]
        assert set(ltnet.__all__) <= set(dir(ltnet))

    @pytest.mark.parametrize("name", list(TOP_LEVEL))
    def test_each_name_is_the_object_its_module_defines(self, name):
        module = importlib.import_module(TOP_LEVEL[name])
        assert getattr(ltnet, name) is getattr(module, name)
        assert _defined_in(getattr(ltnet, name)) == TOP_LEVEL[name]

    @pytest.mark.parametrize("name", SUBMODULES)
    def test_each_submodule_is_the_module(self, name):
        assert getattr(ltnet, name) is importlib.import_module(f"ltnet.{name}")

    def test_the_module_names_its_public_names(self):
        # Each defining module lists the name in its own __all__ as well.
        for name, module in TOP_LEVEL.items():
            assert name in importlib.import_module(module).__all__, (name, module)

    def test_an_unknown_name_raises_attribute_error(self):
        with pytest.raises(AttributeError, match="module 'ltnet' has no attribute 'predict_pair'"):
            ltnet.predict_pair  # noqa: B018


class TestIo:
    def test_all_lists_every_submodule_name(self):
        expected = [name for names in IO_NAMES.values() for name in names]
        assert ltnet.io.__all__ == [*expected, "pairs", "calibration", "outputs", "video", "demo", "atomic"]

    @pytest.mark.parametrize("module, name", [(m, n) for m, names in IO_NAMES.items() for n in names])
    def test_each_name_is_the_object_of_its_submodule(self, module, name):
        value = getattr(importlib.import_module(module), name)
        assert getattr(ltnet.io, name) is value
        assert name in importlib.import_module(module).__all__
        assert _defined_in(value) in (None, module)


class TestModel:
    def test_each_name_is_the_object_of_its_submodule(self):
        for name in ltnet.model.__all__:
            value = getattr(ltnet.model, name)
            module = _defined_in(value)
            if module is not None:
                assert getattr(importlib.import_module(module), name) is value, name


def _imports_after(code: str) -> set[str]:
    """The top-level package names imported by a fresh interpreter after running ``code``."""
    report = "import sys\nprint(' '.join(sorted({name.split('.')[0] for name in sys.modules})))\n"
    script = textwrap.dedent(code) + "\n" + report
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return set(result.stdout.split())


class TestImportCost:
    """``import ltnet`` and ``import ltnet.cli`` stay quick: no torch (about 2 s), numpy or OpenCV."""

    def test_import_ltnet_imports_no_torch(self):
        assert not {"torch", "numpy", "cv2"} & _imports_after("import ltnet")

    def test_import_ltnet_cli_imports_no_torch_numpy_or_opencv(self):
        assert not {"torch", "numpy", "cv2"} & _imports_after("import ltnet.cli")

    def test_the_predict_info_and_export_parsers_import_no_torch(self):
        imported = _imports_after(
            """
            import argparse
            from ltnet import cli
            subparsers = argparse.ArgumentParser().add_subparsers()
            for add in (cli.add_predict_parser, cli.add_info_parser, cli.add_export_parser):
                add(subparsers)
            """
        )
        assert not {"torch", "numpy", "cv2"} & imported

    def test_ltnet_help_imports_no_torch(self):
        assert "torch" not in _imports_after(
            """
            from ltnet.cli import build_parser
            build_parser().format_help()
            """
        )
