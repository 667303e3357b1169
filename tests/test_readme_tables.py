"""The release tables of README.md and docs/ are what tools/readme_tables.py makes of the bench JSON."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "tools" / "readme_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tables = _tool()
MARKED = [
    (path.relative_to(ROOT).as_posix(), match["name"])
    for path in tables.documents()
    for match in tables.MARKER.finditer(path.read_text())
]


def test_the_readme_has_a_generated_results_table():
    assert ("README.md", "results") in MARKED


def test_every_table_is_marked_somewhere():
    assert {name for _, name in MARKED} == set(tables.TABLES)


@pytest.mark.parametrize(("document", "name"), MARKED)
def test_marked_table_equals_the_generated_one(document, name):
    text = (ROOT / document).read_text()
    bodies = [m["body"] for m in tables.MARKER.finditer(text) if m["name"] == name]
    expected = "\n".join(tables.TABLES[name]()) + "\n"
    assert bodies == [expected] * len(bodies), (
        f"{document}: table {name} was edited by hand; run tools/readme_tables.py"
    )


def test_a_hand_edit_is_found():
    text = "<!-- table:realtime -->\n| edited |\n<!-- /table:realtime -->\n"
    assert tables.regenerate(text) != text
    assert tables.regenerate(tables.regenerate(text)) == tables.regenerate(text)


def test_raises_on_an_unknown_table():
    with pytest.raises(ValueError, match="unknown table 'nothing'"):
        tables.regenerate("<!-- table:nothing -->\n<!-- /table:nothing -->\n")
