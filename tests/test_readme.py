"""The README's examples run as written: its Python blocks execute, its command lines parse."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"
FENCE = re.compile(r"```(\w*)\n(.*?)```", re.S)


def _blocks(language: str) -> list[str]:
    return [body for lang, body in FENCE.findall(README.read_text()) if lang == language]


def _command_lines() -> list[str]:
    lines = []
    for body in _blocks(""):
        for line in body.splitlines():
            line = line.split("#", 1)[0].strip()
            if line.startswith("ltnet "):
                lines.append(line)
    return lines


def test_the_readme_has_examples():
    assert _blocks("python") and len(_command_lines()) >= 5


@pytest.mark.parametrize("index", range(len(_blocks("python"))))
def test_python_block_runs(index, tmp_path, monkeypatch):
    pytest.importorskip("skimage")
    monkeypatch.chdir(tmp_path)
    exec(compile(_blocks("python")[index], f"README.md python block {index}", "exec"), {"__name__": "__readme__"})


@pytest.mark.parametrize("line", _command_lines())
def test_command_line_parses(line):
    from ltnet.cli import build_parser

    args = build_parser().parse_args(shlex.split(line)[1:])
    assert callable(args.handler)
