"""Batch prediction on a folder: pairs per second for 1 and 2 processes, and what --resume costs
on a folder where every pair is done.

    python -m bench.predict                                  # 16 pairs of 240x320, 1 and 2 processes
    python -m bench.predict --pairs 4 --size 120x160 --resume-pairs 1000 --json out.json

Each process row runs the command a user runs, in a fresh interpreter: ``ltnet predict LEFT/
RIGHT/ -o OUT`` for one process, ``torchrun --standalone --nproc-per-node N -m ltnet predict ...``
for N, on copies of the Motorcycle pair resized to ``--size`` (the packaged weights), each process
with ``--threads`` = the cores divided by the processes (or ``--threads`` as given). "end-to-end
pairs/s" divides the pairs by the command's wall time (start-up, weight loading and the process
group included); "steady pairs/s" divides them by the slowest process's time in its pairs (the
``total_seconds`` of its report: reading, predicting, writing; the first pair's warm-up included).

The resume rows time a folder of ``--resume-pairs`` pairs whose outputs are all there (tiny files:
--resume checks that they exist and are not empty): ``predict_pairs(..., resume=True)`` in this
process, the pairing of the folder included (median of a few runs), and the command end to end.
The goal: well under a second per 1,000 pairs.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from .harness import add_max_disp, add_threads, machine_info, measure, new_parser, parse_size, print_table, write_json

PROCESS_COLUMNS = (
    ("config", "configuration", ""),
    ("pairs", "pairs", ""),
    ("size", "size", ""),
    ("threads", "threads each", ""),
    ("wall_s", "wall s", ".2f"),
    ("pairs_per_s", "end-to-end pairs/s", ".2f"),
    ("steady_pairs_per_s", "steady pairs/s", ".2f"),
)
RESUME_COLUMNS = (
    ("config", "configuration", ""),
    ("pairs", "pairs", ""),
    ("seconds", "seconds", ".3f"),
    ("per_1000_pairs_s", "s per 1,000 pairs", ".3f"),
)


def _cores() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def make_folders(root: Path, count: int, height: int, width: int) -> tuple[Path, Path]:
    """LEFT/ and RIGHT/ with ``count`` same-named copies (hard links) of the resized Motorcycle pair."""
    import cv2

    from ltnet.io.demo import load_demo_pair

    images = load_demo_pair()[:2]
    folders = root / "left", root / "right"
    for folder, image in zip(folders, images):
        folder.mkdir(parents=True)
        first = folder / "00000.png"
        small = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
        assert cv2.imwrite(str(first), cv2.cvtColor(small, cv2.COLOR_RGB2BGR))
        for index in range(1, count):
            os.link(first, folder / f"{index:05d}.png")
    return folders


def _command(processes: int, left: Path, right: Path, out: Path, max_disp: int, threads: int) -> list[str]:
    launcher = [sys.executable]
    if processes > 1:
        launcher += ["-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(processes)]
    predict = ["-m", "ltnet", "predict", str(left), str(right), "-o", str(out), "--max-disp", str(max_disp), "-q"]
    return [*launcher, *predict, "--threads", str(threads)]


def process_row(processes: int, root: Path, pairs: int, size: str, max_disp: int, threads: int | None) -> dict:
    """Predict a fresh folder with ``processes`` processes; the row of timings."""
    left, right = make_folders(root / f"{processes}p", pairs, *parse_size(size))
    out = root / f"{processes}p" / "out"
    threads = threads or max(1, _cores() // processes)
    start = time.perf_counter()
    subprocess.run(_command(processes, left, right, out, max_disp, threads), check=True, capture_output=True)
    wall = time.perf_counter() - start
    names = ["ltnet-predict.json"] if processes == 1 else [f"ltnet-predict.rank-{k}.json" for k in range(processes)]
    reports = [json.loads((out / name).read_text()) for name in names]
    written = sum(len(report["written"]) for report in reports)
    if written != pairs:
        raise RuntimeError(f"bench.predict: {processes} processes wrote {written} of {pairs} pairs")
    steady = max(sum(entry["total_seconds"] for entry in report["written"]) for report in reports)
    return {
        "config": f"{processes} process{'es' * (processes > 1)}",
        "processes": processes,
        "pairs": pairs,
        "size": size,
        "threads": threads,
        "wall_s": wall,
        "pairs_per_s": pairs / wall,
        "steady_pairs_per_s": pairs / steady,
    }


def resume_rows(root: Path, pairs: int) -> list[dict]:
    """--resume on a folder whose every pair is done: in this process and end to end."""
    from ltnet.io.pairs import pair_folders
    from ltnet.predict import predict_pairs

    left, right = make_folders(root / "resume", pairs, 8, 8)
    out = root / "resume" / "out"
    out.mkdir()
    done = out / "00000.png"
    done.write_bytes(b"done")
    for index in range(1, pairs):
        os.link(done, out / f"{index:05d}.png")

    def no_model():
        raise RuntimeError("bench.predict: --resume built a model on a finished folder")

    def resume() -> None:
        report = predict_pairs(pair_folders(left, right), out, no_model, resume=True)
        assert len(report.skipped) == pairs and len(report) == 0

    timing = measure(resume, min_time=0.5, min_reps=3, warmup=1)
    start = time.perf_counter()
    command = [sys.executable, "-m", "ltnet", "predict", str(left), str(right), "-o", str(out), "--resume", "-q"]
    subprocess.run(command, check=True, capture_output=True)
    wall = time.perf_counter() - start
    seconds = timing["median_ms"] / 1e3
    return [
        {
            "config": "--resume, all done: predict_pairs",
            "pairs": pairs,
            "seconds": seconds,
            "per_1000_pairs_s": seconds / pairs * 1000,
            "spread_ms": [timing["min_ms"], timing["max_ms"]],
        },
        {
            "config": "--resume, all done: the command (start-up included)",
            "pairs": pairs,
            "seconds": wall,
            "per_1000_pairs_s": wall / pairs * 1000,
        },
    ]


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    parser.add_argument("--pairs", type=int, default=16, metavar="N", help="pairs in the folder of the process rows")
    parser.add_argument("--size", default="240x320", metavar="HxW", help="size of the pairs")
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2], metavar="N", help="process counts")
    parser.add_argument(
        "--resume-pairs", type=int, default=1000, metavar="N", help="pairs in the finished folder of the resume rows"
    )
    add_max_disp(parser, 64)
    add_threads(parser, omitted="the cores divided by the processes")
    parser.add_argument(
        "--workdir", type=Path, default=None, metavar="DIR", help="where the folders go (omitted: a temporary folder)"
    )
    args = parser.parse_args(argv)
    info = machine_info()
    print(
        f"ltnet predict on a folder, {info['cpu']} ({_cores()} cores), torch {info['torch']}, commit {info['commit']}"
    )
    with tempfile.TemporaryDirectory(dir=args.workdir) as tmp:
        rows = []
        for processes in args.processes:
            rows.append(process_row(processes, Path(tmp), args.pairs, args.size, args.max_disp, args.threads))
            print(f"  {rows[-1]['config']}: {rows[-1]['pairs_per_s']:.2f} pairs/s end to end", flush=True)
        resume = resume_rows(Path(tmp), args.resume_pairs)
    print()
    print_table(rows, PROCESS_COLUMNS)
    print()
    print_table(resume, RESUME_COLUMNS)
    threads = sorted({row["threads"] for row in rows})
    write_json(args.json, {"rows": rows, "resume_rows": resume}, threads=threads, machine=info)


if __name__ == "__main__":
    main()
