"""The options that more than one ``ltnet`` command takes, each defined once, and the one help
convention of every command.

The help convention (:class:`HelpFormatter`, used by every command through :func:`new_parser`):
help texts are lower-case phrases without a trailing period and never write a default by hand;
every option that takes a value gets ``(default: X)`` appended from where the default is
defined (the option's ``default=``, or for the commands that read ``--config`` the config
dataclass field's); options whose default is None say what omitting them does, ``(omitted:
...)``. Descriptions and epilogs keep their line breaks.

This module imports no torch, numpy or OpenCV, and not the training package (the ``--dataset-arg``
parser imports :mod:`ltnet.train.config` when it runs).
"""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from ..model.constants import DISP_MULTIPLE, MODELS
from ..precision import PRECISION_CHOICES

__all__ = [
    "HelpFormatter",
    "new_parser",
    "shown",
    "option_name",
    "fields_from_args",
    "add_weights",
    "add_model",
    "add_max_disp",
    "add_precision",
    "add_threads",
    "set_threads",
    "add_device",
    "add_no_progress",
    "add_data_options",
    "add_water_options",
    "DATASET_NAMES",
    "key_value",
    "report_weight_warnings",
    "plain_warnings",
]

# The datasets of ltnet.data.datasets.DATASETS, for the help text (that module imports torch;
# tests check the two agree).
DATASET_NAMES = (
    "list",
    "synthetic",
    "sceneflow",
    "flyingthings3d",
    "driving",
    "monkaa",
    "usvinland",
    "spring",
    "kitti2012",
    "kitti2015",
    "middlebury2014",
    "eth3d",
)


def shown(value: Any) -> str:
    """A default as the user would type it (``256 512``, ``0.001``)."""
    if isinstance(value, (tuple, list)):
        return " ".join(shown(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def option_name(dest: str) -> str:
    """``save_npy`` -> ``--save-npy``."""
    return "--" + dest.replace("_", "-")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The one help convention (see the module docstring): ``(default: X)`` appended to the help
    of every option that takes a value, from its ``default=`` or, where that is SUPPRESS (the
    commands that read ``--config``), from :attr:`config_defaults`."""

    config_defaults: Mapping[str, Any] = {}

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.nargs == 0 or not action.option_strings or "%(default)" in text:
            return text  # flags and positionals: nothing to show
        default = self.config_defaults.get(action.dest) if action.default is argparse.SUPPRESS else action.default
        if default is None:
            return text
        return f"{text} (default: {shown(default).replace('%', '%%')})"  # the help is %-formatted next


def new_parser(
    subparsers: argparse._SubParsersAction,
    name: str,
    *,
    config_defaults: Mapping[str, Any] | None = None,
    **kwargs: Any,
) -> argparse.ArgumentParser:
    """The subcommand ``name`` with the one help convention.

    Args:
        config_defaults: the command reads ``--config FILE``: an option left out is then absent
            from the parsed args (SUPPRESS), so the file's value stands; its help shows the
            default from this mapping (dest -> the config field's default).
    """
    formatter: type[HelpFormatter] = HelpFormatter
    if config_defaults is not None:
        kwargs["argument_default"] = argparse.SUPPRESS
        formatter = type("ConfigHelpFormatter", (HelpFormatter,), {"config_defaults": dict(config_defaults)})
    return subparsers.add_parser(name, formatter_class=formatter, **kwargs)


def fields_from_args(config: type, args: argparse.Namespace) -> dict[str, Any]:
    """The parsed options named like a field of the dataclass ``config`` (those given: a
    SUPPRESS-ed option left out is absent), field name -> value."""
    import dataclasses

    names = {field.name for field in dataclasses.fields(config)}
    return {key: value for key, value in vars(args).items() if key in names}


# ----------------------------------------------------------------------------- model options


def add_weights(group: Any, *, required: bool = False, type: Any = Path, help: str | None = None) -> None:
    """``--weights FILE``: a checkpoint, ltnet's or a published one."""
    group.add_argument(
        "--weights",
        required=required,
        type=type,
        metavar="FILE",
        help=help or "checkpoint, ltnet's or a published one (omitted: the packaged weights)",
    )


def add_model(group: Any, *, training: bool = False) -> None:
    """``--model {default,fast}``: which network."""
    text = "which network: default (LTNet, the accurate one) or fast (the real-time FastLTNet, docs/realtime.md)"
    if not training:
        text += " (omitted: default, or with --weights the checkpoint's own)"
    group.add_argument("--model", choices=MODELS, help=text)


def add_max_disp(
    group: Any, default: Any = None, *, any_value: bool = False, multiple: bool = True, clipped: bool = True
) -> None:
    """``--max-disp N``: the disparity search range.

    Args:
        any_value: the command takes any N >= 1 (the network runs at the next multiple of
            DISP_MULTIPLE, and, where ``clipped``, its disparities are clipped to N); else N is
            a multiple of it where ``multiple``.
    """
    text = "disparity search range in pixels"
    if any_value:
        text += f", any N >= 1 (the network runs at the next multiple of {DISP_MULTIPLE}"
        text += "; disparities are clipped to N)" if clipped else ")"
    elif multiple:
        text += f", a multiple of {DISP_MULTIPLE}"
    kwargs = {} if default is None else {"default": default}
    group.add_argument("--max-disp", type=int, metavar="N", help=text, **kwargs)


def add_precision(group: Any, default: Any = None, *, training: bool = False) -> None:
    """``--precision {auto,fp32,bf16}``."""
    if training:
        text = "bf16: forward pass under bfloat16 autocast, losses and optimiser in float32; auto: bf16 where native"
    else:
        text = (
            "bf16 runs under CPU autocast; auto: bf16 where the CPU has AMX or AVX512-BF16, else fp32 "
            "(`ltnet info` says which)"
        )
    kwargs = {} if default is None else {"default": default}
    group.add_argument("--precision", choices=PRECISION_CHOICES, help=text, **kwargs)


def add_threads(group: Any) -> None:
    """``--threads N``: torch threads of each process (one rule for every command:
    :func:`ltnet.train.distributed.threads_per_process` when omitted)."""
    text = "torch threads of each process (omitted: torch's default; under torchrun the cores divided by "
    text += "the processes per machine)"
    group.add_argument("--threads", type=int, metavar="N", help=text)


def set_threads(threads: int | None) -> None:
    """``torch.set_num_threads(threads)``; None: what :func:`add_threads` says (torch's default,
    or under torchrun the cores divided by the processes per machine). ValueError below 1."""
    if threads is None:
        from ltnet.train.distributed import threads_per_process

        threads = threads_per_process()
    if threads is not None:
        import torch

        if threads < 1:
            raise ValueError(f"--threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)


def add_device(group: Any, choices: Any, default: Any = None, *, what: str = "") -> None:
    """``--device {auto,cpu,cuda}``; ``what`` runs there (e.g. "an LTNet teacher")."""
    text = f"where {what} runs (auto: CUDA when available)" if what else "auto: CUDA when available"
    kwargs = {} if default is None else {"default": default}
    group.add_argument("--device", choices=choices, help=text, **kwargs)


def add_no_progress(group: Any) -> None:
    """``--no-progress`` (dest ``progress``)."""
    group.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")


# ------------------------------------------------------------------------------ data options


def key_value(text: str) -> tuple[str, Any]:
    from ..train.config import parse_key_value

    try:
        return parse_key_value(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_data_options(parser: argparse.ArgumentParser, required: bool = False) -> None:
    """The dataset: ``--dataset``, ``--data-root``, ``--list``, ``--dataset-arg``."""
    data = parser.add_argument_group("data")
    data.add_argument("--dataset", metavar="NAME", required=required, help=", ".join(DATASET_NAMES))
    data.add_argument(
        "--data-root", metavar="DIR", help="the dataset's folder (list files: what their paths are relative to)"
    )
    data.add_argument(
        "--list", dest="list_file", metavar="FILE", help="list file of --dataset list: lines 'left right disparity'"
    )
    data.add_argument(
        "--dataset-arg",
        dest="dataset_args",
        action="append",
        type=key_value,
        metavar="KEY=VALUE",
        help="a dataset constructor argument, repeatable (e.g. split=train fold=2 png_scale=0.196)",
    )


def add_water_options(group: Any) -> None:
    """``--water-masks DIR`` and ``--keep-water-labels`` (dest ``exclude_water``)."""
    group.add_argument(
        "--water-masks", metavar="DIR", help="folder of <sample name>.png water masks (non-zero = water)"
    )
    group.add_argument(
        "--keep-water-labels",
        dest="exclude_water",
        action="store_false",
        help="keep the water pixels in the labels (the paper removes them)",
    )


def report_weight_warnings(args: argparse.Namespace, build: Callable[[], Any]) -> Any:
    """Call ``build()`` (it loads weights); print a missing-default-weights warning as one plain
    line, ``ltnet <command>: warning: ...``."""
    import sys
    import warnings

    from ..model.loading import NoDefaultWeightsWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NoDefaultWeightsWarning)
        result = build()
    for warning in caught:
        # One plain line instead of a warnings-module report with file and line.
        print(f"ltnet {args.command}: warning: {warning.message}", file=sys.stderr)
    return result


@contextlib.contextmanager
def plain_warnings(command: str, *categories: type[Warning]) -> Iterator[None]:
    """Within the block, each warning of ``categories`` is printed as it comes, as one plain line
    on stderr, ``ltnet <command>: warning: ...`` (not across a progress bar), every time."""
    import sys
    import warnings

    from tqdm import tqdm

    with warnings.catch_warnings():
        original = warnings.showwarning

        def show(message, category, filename, lineno, file=None, line=None):
            if issubclass(category, categories):
                tqdm.write(f"ltnet {command}: warning: {message}", file=sys.stderr)
            else:
                original(message, category, filename, lineno, file, line)

        for category in categories:
            warnings.simplefilter("always", category)
        warnings.showwarning = show  # catch_warnings puts the original back
        yield
