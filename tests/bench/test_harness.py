"""bench.harness, the one harness of the benchmarks: its JSON holds the machine record and the
rows, its shared flags parse, and every benchmark builds its parser from it."""

from __future__ import annotations

import importlib
import json

import pytest

from bench import harness

# Every benchmark with a command line (bench.validation only re-exports ltnet.train.validation).
BENCHMARKS = (
    "accuracy",
    "adapt",
    "checkpoints",
    "confidence",
    "kernels",
    "model",
    "profile",
    "refinement",
    "regions",
    "synthetic",
    "train",
)


def test_json_holds_the_machine_record_and_the_rows(tmp_path):
    rows = [{"op": "topk_soft_argmin", "median_ms": 1.5}, {"op": "forward_warp", "median_ms": 0.5}]
    path = tmp_path / "out" / "bench.json"
    harness.write_json(path, {"rows": rows}, threads=[1, 2])
    written = json.loads(path.read_text())
    assert list(written) == ["machine", "machine_record", "rows"]
    assert written["rows"] == rows
    record = written["machine_record"]
    for key in ("cpu_model", "isa_flags", "aten_cpu_capability", "torch", "threads", "commit"):
        assert key in record, key
    assert record["threads"] == [1, 2]
    assert written["machine"]["cpu"] == record["cpu_model"]


def test_json_is_not_written_without_a_path(tmp_path, capsys):
    harness.write_json(None, {"rows": []})
    assert capsys.readouterr().out == "" and list(tmp_path.iterdir()) == []


def test_the_shared_flags_parse_with_their_defaults():
    parser = harness.new_parser("doc")
    harness.add_weights(parser)
    harness.add_max_disp(parser)
    harness.add_precision(parser, "auto")
    harness.add_threads(parser, 2)
    defaults = parser.parse_args([])
    assert (defaults.json, defaults.weights, defaults.max_disp, defaults.precision, defaults.threads) == (
        None,
        None,
        192,
        "auto",
        2,
    )
    given = parser.parse_args(
        ["--json", "o.json", "--weights", "w.pt", "--max-disp", "64", "--precision", "fp32", "--threads", "1"]
    )
    assert (given.json, given.weights, given.max_disp, given.precision, given.threads) == (
        "o.json",
        "w.pt",
        64,
        "fp32",
        1,
    )


def test_many_thread_counts_parse_as_a_list():
    parser = harness.new_parser("doc")
    harness.add_threads(parser, [1, 2], many=True)
    assert parser.parse_args([]).threads == [1, 2]
    assert parser.parse_args(["--threads", "1", "4"]).threads == [1, 4]


def test_measure_times_at_least_min_reps_calls():
    calls = []
    timing = harness.measure(lambda: calls.append(1), min_time=0.0, min_reps=3, warmup=1)
    assert timing["reps"] == 3 and len(calls) == 4
    assert timing["min_ms"] <= timing["median_ms"] <= timing["max_ms"]


def test_measure_alternating_calls_each_in_turn():
    order = []
    timing = harness.measure_alternating(
        {"a": lambda: order.append("a"), "b": lambda: order.append("b")}, min_time=0.0, min_reps=3, warmup=1
    )
    assert order == ["a", "b"] * 4  # one warm-up round, then three timed ones, interleaved
    assert timing["a"]["reps"] == timing["b"]["reps"] == 3
    assert timing["b"]["min_ms"] <= timing["b"]["median_ms"] <= timing["b"]["max_ms"]


def test_print_table_shows_a_dash_for_a_missing_key(capsys):
    harness.print_table([{"a": 1.234}, {}], [("a", "A", ".1f")])
    assert capsys.readouterr().out.splitlines() == ["| A   |", "|-----|", "| 1.2 |", "|   - |"]


@pytest.mark.parametrize("name", BENCHMARKS)
def test_every_benchmark_takes_json_from_the_harness(name, capsys):
    module = importlib.import_module(f"bench.{name}")
    with pytest.raises(SystemExit) as exit_info:
        module.main(["--help"])
    assert exit_info.value.code == 0
    assert "--json PATH" in capsys.readouterr().out


def test_the_old_timing_module_is_the_harness():
    from bench import _timing

    for name in _timing.__all__:
        assert getattr(_timing, name) is getattr(harness, name), name
