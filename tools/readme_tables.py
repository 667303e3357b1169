"""Regenerate the tables of README.md and docs/*.md that change with every release, from the bench JSON.

    python tools/readme_tables.py            # rewrite every marked table in place
    python tools/readme_tables.py --check    # exit 1, naming each table that differs (no writes)

A generated table sits between two comments, and nothing between them is kept::

    <!-- table:results -->
    ...
    <!-- /table:results -->

The tables are the functions in ``TABLES``; each reads the JSON files under ``bench/results/``
(``RESULTS``) that ``python -m bench.checkpoints --json``, ``python -m bench.adapt --json`` and
``python -m bench.model --realtime --json`` write. A new release replaces those files and runs
this script; ``tests/test_readme_tables.py`` fails while a marked table differs from what this
script makes of them, so a table edited by hand fails the tests.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
# The bench output behind each table (bench/results/README.md says where each came from).
CHECKPOINTS = {
    "default": "checkpoints_default.json",  # bench.checkpoints ltnet/weights/ltnet_default.pt --bf16
    "default_scale": "checkpoints_default_scale1.25.json",  # the same with --scale 1.25
    "fast": "checkpoints_fast.json",  # bench.checkpoints for ltnet/weights/ltnet_fast.pt's snapshot
    "fast_64": "checkpoints_fast_64.json",  # the same, --max-disp 64, for ltnet_fast_64.pt's snapshot
}
ADAPT = "adapt_default.json"  # bench.adapt --steps 10,30 with the default weights
REALTIME = ("model_realtime_run1.json", "model_realtime_run2.json")  # bench.model --realtime --threads 2
SCALE = 1.25  # the scale of CHECKPOINTS["default_scale"]
ADAPT_STEPS = 30

PAIRS = (
    ("motorcycle", "Motorcycle (Middlebury 2014)"),
    ("teddy", "Teddy (Middlebury 2003)"),
    ("sceneflow", "SceneFlow frame"),
)
OAKD = "OAK-D, 12 greyscale pairs (photometric proxy)"
SCORE = "validation score (below 1 beats SGBM)"
SIZES = (("320x640/64", "320x640 / 64"), ("384x1248/192", "384x1248 / 192"))
SIZES_MAX_DISP = {"320x640/64": 64, "384x1248/192": 192}
FAST_64 = 64  # the narrow range the fast model ships weights for
# bench.model's realtime rows, by the start of their "config".
MODELS = (("default", "default model"), ("fast", "fast model"), ("sgbm", "StereoSGBM"))
# Which files may hold marked tables.
DOCUMENTS = ("README.md", "docs/*.md")
WIDTH = 100  # the wrap of the captions under the tables
MARKER = re.compile(r"(<!-- table:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /table:(?P=name) -->)", re.S)


def load(name: str) -> dict[str, Any]:
    return json.loads((RESULTS / name).read_text())


def only_row(report: dict[str, Any], name: str) -> dict[str, Any]:
    """The one scored weights file of a bench.checkpoints report."""
    rows = report["rows"]
    if len(rows) != 1:
        raise ValueError(f"readme_tables: {name} must score one weights file, got {len(rows)} rows")
    return rows[0]


def accuracy_cell(row: dict[str, Any] | None, pair: str, sgbm: dict[str, Any], bold: bool = True) -> str:
    """'EPE / bad-3' of one pair (EPE alone where bad-3 was not recorded), in bold where the EPE
    is below SGBM's; empty where the row has no number for the pair."""
    if row is None or f"{pair}_epe" not in row:
        return ""
    text = f"{row[f'{pair}_epe']:.2f}"
    if f"{pair}_bad3" in row:
        text += f" / {row[f'{pair}_bad3']:.1f}"
    return f"**{text}**" if bold and row[f"{pair}_epe"] < sgbm[f"{pair}_epe"] else text


def value_cell(row: dict[str, Any] | None, key: str, spec: str, sgbm: dict[str, Any], bold: bool = True) -> str:
    if row is None or key not in row:
        return ""
    text = format(row[key], spec)
    return f"**{text}**" if bold and row[key] < sgbm[key] else text


def adaptation_row(report: dict[str, Any], steps: int) -> dict[str, Any]:
    """bench.adapt's rows after ``steps`` steps, in bench.checkpoints' keys ({pair}_epe, {pair}_bad3)."""
    out = {}
    for row in report["rows"]:
        if row["method"] == f"+ adaptation, {steps} steps":
            out[f"{row['pair']}_epe"], out[f"{row['pair']}_bad3"] = row["epe"], row["bad3"]
    return out


def realtime_runs() -> list[dict[str, Any]]:
    return [load(name) for name in REALTIME]


def realtime_row(run: dict[str, Any], size: str, model: str) -> dict[str, Any]:
    prefix = dict(MODELS)[model]
    (row,) = [r for r in run["realtime_rows"] if r["size"] == size and r["config"].startswith(prefix)]
    return row


def milliseconds(value: float) -> str:
    return f"{value:,.0f}"


def median_range(size: str, model: str) -> str:
    """'low-high' over the runs' medians, in whole milliseconds."""
    medians = [realtime_row(run, size, model)["median_ms"] for run in realtime_runs()]
    low, high = milliseconds(min(medians)), milliseconds(max(medians))
    return low if low == high else f"{low}-{high}"


def machine_names(reports: list[dict[str, Any]]) -> str:
    """'AMD EPYC, AVX2, 2026-12-23' (CPU, ATen's level, date) for each machine of ``reports``."""
    names = []
    for report in reports:
        machine = report["machine"]
        text = machine["cpu"] + (f", {machine['cpu_capability']}" if "cpu_capability" in machine else "")
        date = machine["date"].split()[0]
        if (text, date) not in names:
            names.append((text, date))
    return "; ".join(f"{text}, {date}" for text, date in names)


def precisions(runs: list[dict[str, Any]]) -> str:
    """The precisions the models ran in ("fp32"), from the end of bench.model's "config" names."""
    found = {row["config"].rsplit(", ", 1)[1] for run in runs for row in run["realtime_rows"] if ", " in row["config"]}
    return "/".join(sorted(found))


def paragraph(text: str) -> list[str]:
    return textwrap.wrap(text, width=WIDTH, break_long_words=False, break_on_hyphens=False)


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(cells) + " |" for cells in rows]


def results_table() -> list[str]:
    """README: both models against StereoSGBM, accuracy per pair and time per size (the fast model
    in two columns, one per shipped range: a search of 64 px or less runs the 64 px weights)."""
    keys = ("default", "default_scale", "fast", "fast_64")
    default, scaled, fast, fast64 = (load(CHECKPOINTS[key]) for key in keys)
    sgbm = default["sgbm"]
    columns = [None, *(only_row(report, key) for report, key in zip((default, scaled, fast, fast64), keys))]
    rows = []
    for pair, label in PAIRS:
        rows.append([f"{label}, EPE px / bad-3 %", accuracy_cell(sgbm, pair, sgbm, bold=False)])
        rows[-1] += [accuracy_cell(row, pair, sgbm) for row in columns[1:]]
    rows.append([OAKD, value_cell(sgbm, "oakd", ".2f", sgbm, bold=False)])
    rows[-1] += [value_cell(row, "oakd", ".2f", sgbm) for row in columns[1:]]
    rows.append([SCORE, value_cell(sgbm, "score", ".3f", sgbm, bold=False)])
    rows[-1] += [value_cell(row, "score", ".3f", sgbm) for row in columns[1:]]
    for size, label in SIZES:
        times = {model: median_range(size, model) for model, _ in MODELS}
        # bench.model's fast row is what StereoMatcher(model="fast") runs: the 64 px weights at 64 px.
        narrow = SIZES_MAX_DISP[size] <= FAST_64
        fast_cells = ["", times["fast"]] if narrow else [times["fast"], ""]
        rows.append([f"ms at {label}, 2 threads", times["sgbm"], times["default"], "", *fast_cells])
    header = [
        "",
        "StereoSGBM",
        '`model="default"`',
        f"default, `scale={SCALE}`",
        '`model="fast"`, 192 px weights',
        f'`model="fast"`, {FAST_64} px weights',
    ]
    checkpoints = [load(CHECKPOINTS[key]) for key in ("default", "fast", "fast_64")]
    scored = ", ".join(label.split(" (")[0] for pair, label in PAIRS if f"{pair}_epe" in columns[4])
    caption = (
        f"Accuracy: `python -m bench.checkpoints`, fp32 ({machine_names(checkpoints)}); the {FAST_64} px weights "
        f"serve searches of {FAST_64} px or less and are scored on the pairs whose ground truth lies within "
        f"that ({scored} and OAK-D). Times: `python -m bench.model --realtime --threads 2`, the range of "
        f"{len(REALTIME)} runs' medians ({machine_names(realtime_runs())}; {precisions(realtime_runs())}, "
        "what `auto` runs there)."
    )
    return [*table(header, rows), "", *paragraph(caption)]


def shipped_table() -> list[str]:
    """docs/default_weights.md: the shipped default weights per pair, at scale 1 and SCALE and adapted."""
    default, scaled = load(CHECKPOINTS["default"]), load(CHECKPOINTS["default_scale"])
    sgbm = default["sgbm"]
    adapted = adaptation_row(load(ADAPT), ADAPT_STEPS)
    columns = [only_row(default, "default"), only_row(scaled, "default_scale"), adapted]
    rows = [
        [label, accuracy_cell(sgbm, pair, sgbm, bold=False)] + [accuracy_cell(r, pair, sgbm) for r in columns]
        for pair, label in PAIRS
    ]
    rows.append([OAKD, value_cell(sgbm, "oakd", ".2f", sgbm, bold=False)])
    rows[-1] += [value_cell(r, "oakd", ".2f", sgbm) for r in columns]
    rows.append([SCORE, value_cell(sgbm, "score", ".3f", sgbm, bold=False)])
    rows[-1] += [value_cell(r, "score", ".3f", sgbm) for r in columns]
    precision = load(ADAPT)["precision"]
    header = [
        "pair",
        "StereoSGBM",
        "LTNet",
        f"LTNet, `scale={SCALE}`",
        f"LTNet + {ADAPT_STEPS} steps of adaptation ({precision})",
    ]
    return table(header, rows)


def models_table() -> list[str]:
    """docs/speed.md: the two models' time per size beside StereoSGBM, and their validation score."""
    scores = {key: only_row(load(CHECKPOINTS[key]), key)["score"] for key in ("default", "fast", "fast_64")}
    rows = [
        [f"{label}, 2 threads"] + [f"{median_range(size, m)} ms" for m in ("default", "fast", "sgbm")]
        for size, label in SIZES
    ]
    narrow = only_row(load(CHECKPOINTS["fast_64"]), "fast_64")
    pairs = sum(f"{pair}_epe" in narrow for pair, _ in PAIRS) + ("oakd" in narrow)
    fast = f"{scores['fast']:.3f} (192 px weights), {scores['fast_64']:.3f} ({FAST_64} px weights, {pairs} pairs)"
    rows.append([SCORE, f"{scores['default']:.3f}", fast, "1.000"])
    header = ["", '`model="default"` (LTNet as published)', '`model="fast"` (FastLTNet)', "StereoSGBM (3-way)"]
    caption = (
        f"Times: `python -m bench.model --realtime --threads 2`, the range of {len(REALTIME)} runs' medians "
        f"({machine_names(realtime_runs())}; {precisions(realtime_runs())}, what `auto` runs there)."
    )
    return [*table(header, rows), "", *paragraph(caption)]


def realtime_table() -> list[str]:
    """docs/realtime.md: every run of bench.model --realtime, median (min-max) per size and model."""

    def timed(row: dict[str, Any]) -> str:
        spread = f" ({row['min_ms']:.1f}-{row['max_ms']:.1f})" if "min_ms" in row else ""
        return f"{row['median_ms']:.1f}{spread} ms"

    rows = []
    for size, label in SIZES:
        for number, run in enumerate(realtime_runs(), start=1):
            sgbm, fast, default = (realtime_row(run, size, m) for m in ("sgbm", "fast", "default"))
            rows.append(
                [
                    f"{label}, run {number}",
                    timed(sgbm),
                    timed(fast),
                    f"{fast['x_sgbm']:.2f}",
                    f"{milliseconds(default['median_ms'])} ms",
                    f"{default['x_sgbm']:.1f}",
                ]
            )
    return table(["size / range", "StereoSGBM", "fast model", "x SGBM", "default model", "x SGBM"], rows)


TABLES: dict[str, Callable[[], list[str]]] = {
    "results": results_table,
    "shipped": shipped_table,
    "models": models_table,
    "realtime": realtime_table,
}


def documents() -> list[Path]:
    return sorted({path for pattern in DOCUMENTS for path in ROOT.glob(pattern)})


def regenerate(text: str, where: str = "text") -> str:
    """``text`` with every marked table replaced by what ``TABLES`` makes of the bench JSON."""

    def replace(match: re.Match) -> str:
        name = match["name"]
        if name not in TABLES:
            raise ValueError(f"readme_tables: {where} marks an unknown table {name!r}; known: {sorted(TABLES)}")
        return match.group(1) + "\n".join(TABLES[name]()) + "\n" + match.group(4)

    return MARKER.sub(replace, text)


def stale() -> list[str]:
    """'FILE: table NAME' for every marked table that differs from its generated text."""
    out = []
    for path in documents():
        text = path.read_text()
        new = regenerate(text, str(path.relative_to(ROOT)))
        if new != text:
            old_bodies = {m["name"]: m["body"] for m in MARKER.finditer(text)}
            new_bodies = {m["name"]: m["body"] for m in MARKER.finditer(new)}
            out += [f"{path.relative_to(ROOT)}: table {n}" for n in old_bodies if old_bodies[n] != new_bodies[n]]
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 if a table differs")
    args = parser.parse_args(argv)
    if args.check:
        differing = stale()
        for line in differing:
            print(f"differs from the bench JSON: {line} (run python tools/readme_tables.py)")
        return 1 if differing else 0
    for path in documents():
        text = path.read_text()
        new = regenerate(text, str(path.relative_to(ROOT)))
        if new != text:
            path.write_text(new)
            print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
