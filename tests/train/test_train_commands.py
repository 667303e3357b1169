"""The training commands' parsers: one help convention (defaults appended from where they are
defined, never written by hand), choices from their homes, config-file values that stand, and
no torch at import.
"""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys
import textwrap

import pytest

from ltnet.cli.cross_validate import add_cross_validate_parser
from ltnet.cli.distill import add_distill_parser
from ltnet.cli.evaluate import add_evaluate_parser
from ltnet.cli.teacher_labels import add_teacher_labels_parser
from ltnet.cli.train import add_train_parser
from ltnet.cli.training import config_from_args
from ltnet.model.constants import WARP_ROUNDINGS
from ltnet.precision import PRECISION_CHOICES
from ltnet.train.config import DEVICES, SCHEDULES, DistillConfig, TrainConfig

ADDERS = {
    "train": add_train_parser,
    "evaluate": add_evaluate_parser,
    "distill": add_distill_parser,
    "teacher-labels": add_teacher_labels_parser,
    "cross-validate": add_cross_validate_parser,
}


def build() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    parser = argparse.ArgumentParser(prog="ltnet")
    subparsers = parser.add_subparsers(dest="command", required=True)
    return parser, {name: add(subparsers) for name, add in ADDERS.items()}


def option(parser: argparse.ArgumentParser, flag: str) -> argparse.Action:
    return next(a for a in parser._actions if flag in a.option_strings)


def help_lines(parser: argparse.ArgumentParser, monkeypatch) -> dict[str, str]:
    """Each option's help entry as one line (a wide terminal; a long invocation's help, which
    argparse puts on the next lines, joined to it), by its first flag."""
    monkeypatch.setenv("COLUMNS", "1000")
    lines: dict[str, str] = {}
    current = None
    for line in parser.format_help().splitlines():
        words = line.split()
        if words and words[0].startswith("--") and line.startswith("  ") and words[0].rstrip(",") not in lines:
            current = words[0].rstrip(",")  # the first time: later ones are the epilog's examples
            lines[current] = line.strip()
        elif current is not None and words and line.startswith(" " * 6):
            lines[current] += " " + line.strip()
        else:
            current = None
    return lines


def shown(value) -> str:
    if isinstance(value, tuple):
        return " ".join(shown(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def test_importing_the_commands_and_the_package_imports_no_torch():
    code = textwrap.dedent("""
        import sys
        import ltnet.train, ltnet.cli.train, ltnet.cli.training
        ltnet.train.TrainConfig
        print("torch" in sys.modules)
    """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"


def test_no_help_text_writes_a_default_by_hand():
    _, parsers = build()
    for name, parser in parsers.items():
        for action in parser._actions:
            assert "(default:" not in (action.help or ""), f"ltnet {name} {action.option_strings}"


@pytest.mark.parametrize("command", ["train", "distill", "cross-validate"])
def test_training_options_show_the_config_dataclass_defaults(command, monkeypatch):
    _, parsers = build()
    lines = help_lines(parsers[command], monkeypatch)
    defaults = {f.name: f.default for c in (TrainConfig, DistillConfig) for f in dataclasses.fields(c)}
    checked = 0
    for action in parsers[command]._actions:
        default = defaults.get(action.dest, dataclasses.MISSING)
        if action.nargs == 0 or default in (None, dataclasses.MISSING):
            continue
        assert lines[action.option_strings[0]].endswith(f"(default: {shown(default)})"), action.option_strings
        checked += 1
    assert checked >= 20
    assert lines["--crop"].endswith("(default: 256 512)") and lines["--lr"].endswith("(default: 0.001)")


def test_options_without_a_config_field_show_their_own_default(monkeypatch):
    _, parsers = build()
    lines = help_lines(parsers["cross-validate"], monkeypatch)
    assert lines["--folds"].endswith("(default: 5)") and lines["--fold-seed"].endswith("(default: 0)")
    assert lines["--grad-clip"].endswith("(omitted: no clipping)")  # a None default: what omitting it does


def test_evaluate_and_teacher_labels_defaults_are_the_training_ones():
    parser, _ = build()
    args = parser.parse_args(["evaluate", "--dataset", "list", "--weights", "w.pt"])
    assert (args.max_disp, args.workers, args.device) == (TrainConfig.max_disp, TrainConfig.workers, TrainConfig.device)
    args = parser.parse_args(["teacher-labels", "--dataset", "list", "--teacher", "sgbm", "--out", "labels"])
    assert (args.max_disp, args.device) == (TrainConfig.max_disp, TrainConfig.device)


def test_an_option_left_out_keeps_the_config_file_value_and_one_given_wins(tmp_path):
    toml = tmp_path / "run.toml"
    toml.write_text('dataset = "synthetic"\nsteps = 10\nbatch_size = 4\nlr = 2e-3\ncrop = [64, 128]\nmax_disp = 32\n')
    parser, _ = build()
    config = config_from_args(parser.parse_args(["train", "--config", str(toml), "--steps", "3"]))
    assert (config.steps, config.batch_size, config.lr) == (3, 4, 2e-3)
    # Given on the command line, even the dataclass default wins over the file.
    config = config_from_args(parser.parse_args(["train", "--config", str(toml), "--batch-size", "8"]))
    assert config.batch_size == 8 == TrainConfig.batch_size


def test_choices_come_from_their_homes():
    from ltnet.data.datasets import DATASETS
    from ltnet.metrics import TABLE_COLUMNS

    _, parsers = build()
    assert tuple(option(parsers["train"], "--warp-rounding").choices) == WARP_ROUNDINGS
    assert tuple(option(parsers["train"], "--precision").choices) == PRECISION_CHOICES
    assert tuple(option(parsers["train"], "--schedule").choices) == tuple(SCHEDULES)
    for name in ("train", "evaluate", "teacher-labels"):
        assert tuple(option(parsers[name], "--device").choices) == DEVICES
    # Those two live in modules that import torch: the parser keeps a copy, checked here.
    assert tuple(option(parsers["evaluate"], "--metrics").choices) == tuple(TABLE_COLUMNS)
    listed = option(parsers["train"], "--dataset").help.split(", ")
    assert sorted(listed) == sorted(DATASETS)


def test_schedule_help_describes_the_presets_from_their_table(monkeypatch):
    _, parsers = build()
    line = help_lines(parsers["train"], monkeypatch)["--schedule"]
    for name, preset in SCHEDULES.items():
        if "epochs" in preset:
            assert f"{name}: {preset['epochs']} epochs, lr x {preset['gamma']:g}" in line


def test_every_command_follows_the_one_help_convention():
    """The inference commands too: no default written by hand, and one text per shared flag."""
    from ltnet.cli import build_parser

    parser = build_parser()
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    texts: dict[str, set[str]] = {}
    for name, command in subparsers.choices.items():
        for action in command._actions:
            assert "(default:" not in (action.help or ""), f"ltnet {name} {action.option_strings}"
            if action.option_strings:
                texts.setdefault(action.option_strings[-1], set()).add(action.help)
    assert len(texts["--threads"]) == 1 and len(texts["--no-progress"]) == 1
    assert len(texts["--keep-water-labels"]) == 1


def test_adapt_has_an_option_per_adapt_config_field_and_passes_them_all(monkeypatch, tmp_path):
    from ltnet.cli.adapt import add_adapt_parser
    from ltnet.train.config import AdaptConfig

    parser = argparse.ArgumentParser(prog="ltnet")
    adapt = add_adapt_parser(parser.add_subparsers(dest="command", required=True))
    for field in dataclasses.fields(AdaptConfig):
        assert option(adapt, "--" + field.name.replace("_", "-")).default == field.default, field.name
    seen = {}

    def fake(left, right, out, **kwargs):
        seen.update(kwargs)
        raise KeyboardInterrupt

    monkeypatch.setattr("ltnet.train.adapt_folder.adapt_to_folder", fake)
    args = parser.parse_args(["adapt", str(tmp_path), "--out", str(tmp_path / "run"), "--crop", "64", "128"])
    with pytest.raises(KeyboardInterrupt):
        args.handler(args)
    expected = {**dataclasses.asdict(AdaptConfig()), "crop": (64, 128)}
    assert {key: seen[key] for key in expected} == expected
