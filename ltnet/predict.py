"""Files in, files out: the disparity of every pair of a folder layout, written as the output kinds
asked for (what ``ltnet predict LEFT_DIR RIGHT_DIR -o OUT`` does).

A run survives faults and scales out:

- every file is written whole or not at all (:func:`ltnet.io.atomic.atomic_write`), and the
  temporaries a killed run left are deleted by the next one;
- a pair that cannot be read, predicted or written (:data:`PAIR_ERRORS`) is reported
  (``on_failure``, a line on stderr by default) and the run goes on; ``fail_fast=True`` stops
  at the first;
- ``resume=True`` skips the pairs whose outputs are all there;
- ``shard=(K, N)`` does the K-th of N contiguous blocks of the pairs (one process of a torchrun
  job, or one task of a cluster array);
- the run's record, :class:`PredictionReport`, is written to ``OUT/ltnet-predict.json``
  (``ltnet-predict.rank-K.json`` for a shard) and returned.

Example:
    >>> import ltnet
    >>> report = ltnet.predict_folder("lefts/", "rights/", "out/", outputs=("png", "npy"))  # doctest: +SKIP
    >>> report.summary()  # doctest: +SKIP
    '2 pairs: 2 written, 0 skipped, 0 failed'
    >>> report[0].files  # doctest: +SKIP
    {'png': PosixPath('out/0001.png'), 'npy': PosixPath('out/0001.npy')}

Shape letters: H x W image size.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import cv2

from ._types import PathLike
from .inference import StereoMatcher
from .io.atomic import atomic_write, remove_partial_files
from .io.calibration import Calibration, check_depth_range
from .io.outputs import (
    DEFAULT_OUTPUTS,
    check_min_confidence,
    check_outputs,
    check_writable,
    needs_confidence,
    output_paths,
    write_outputs,
)
from .io.pairs import ImagePair, check_pairs, pair_folders, read_pair
from .pair_order import SwappedPairWarning

__all__ = [
    "REPORT_NAME",
    "PAIR_ERRORS",
    "Prediction",
    "Failure",
    "PredictionReport",
    "PredictionInterrupted",
    "predict_pairs",
    "predict_folder",
    "shard_pairs",
    "report_name",
    "merge_reports",
    "write_report",
]

# A matcher, a function that builds one (called once the inputs are checked), or None for
# StereoMatcher() with the shipped weights.
MatcherLike = StereoMatcher | Callable[[], StereoMatcher] | None

# The run report in the output folder (a shard's: report_name()).
REPORT_NAME = "ltnet-predict.json"
# How a run ended: every pair tried; stopped at an error (fail_fast, or one that every later pair
# would hit); interrupted (KeyboardInterrupt). Ordered from best to worst, for merge_reports.
STATUSES = ("complete", "stopped", "interrupted")
# Write errors of the whole output folder: every later pair would fail the same way, so the run
# stops instead of predicting pairs it cannot write.
FOLDER_WIDE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS})
# What a pair can fail with and the run go on: a file that cannot be read or written, an image
# that is not one or has another size (ValueError, DataFormatError), torch or OpenCV refusing it
# (out of memory included). Anything else is a bug: it stops the run with its traceback.
PAIR_ERRORS = (OSError, ValueError, RuntimeError, MemoryError, cv2.error)


@dataclass(frozen=True)
class Prediction:
    """What was done for one pair.

    Attributes:
        pair: the pair's files and name.
        files: output kind -> the file written (``{"png": out/<name>.png, ...}``).
        size: (H, W) of the pair.
        seconds: wall time of :meth:`StereoMatcher.compute` alone (the first pair of a size
            includes the warm-up).
        total_seconds: wall time of the pair: reading, predicting and writing it.
        depth_left_out: the pixels with a disparity that ``depth`` and ``ply`` left out (outside
            the depth range, or below 1 px of disparity: see
            :meth:`~ltnet.io.calibration.Calibration.depth_limits`); None when neither was written.
    """

    pair: ImagePair
    files: dict[str, Path]
    size: tuple[int, int]
    seconds: float
    total_seconds: float = 0.0
    depth_left_out: int | None = None


@dataclass(frozen=True)
class Failure:
    """A pair that could not be read, predicted or written.

    Attributes:
        pair: the pair.
        error: why, the exception's message (its type prepended unless OSError or ValueError).
        seconds: wall time spent on the pair before it failed.
    """

    pair: ImagePair
    error: str
    seconds: float


@dataclass(eq=False)
class PredictionReport(Sequence[Prediction]):
    """The record of one :func:`predict_pairs` run, also written as JSON (:meth:`to_dict`).

    As a sequence it holds the :class:`Prediction` of each pair written (``report[0].files``,
    ``len(report)``), which is what :func:`predict_pairs` returned before it returned a report.

    Attributes:
        written: the Prediction of each pair predicted and written now, in order.
        skipped: the pairs whose outputs were all there already (``resume=True``).
        failed: the :class:`Failure` of each pair that failed.
        status: ``"complete"`` (every pair tried), ``"stopped"`` (at an error: ``fail_fast``,
            or one every later pair would hit, such as a full disk) or ``"interrupted"``.
        pairs: how many pairs the run had to do (its shard's).
        out_dir: the output folder.
        shard: (rank, world_size); (0, 1) for a whole run.
        options: the options the run was given, as recorded.
        model: what ran (network, precision, max_disp, threads, ...); None when no matcher was
            built because nothing was left to predict.
        started: local time the run started, ISO 8601.
        seconds: wall time of the run.
        path: the JSON file written, or None where it could not be (the run was stopping).
    """

    written: list[Prediction]
    skipped: list[ImagePair]
    failed: list[Failure]
    status: str
    pairs: int
    out_dir: Path
    shard: tuple[int, int] = (0, 1)
    options: dict[str, Any] = field(default_factory=dict)
    model: dict[str, Any] | None = None
    started: str = ""
    seconds: float = 0.0
    path: Path | None = None

    def __len__(self) -> int:
        return len(self.written)

    def __getitem__(self, index):  # an int gives a Prediction, a slice a list of them
        return self.written[index]

    @property
    def ok(self) -> bool:
        """Every pair was tried and none failed."""
        return self.status == "complete" and not self.failed

    def summary(self) -> str:
        """``"12 pairs: 11 written, 0 skipped, 1 failed"`` (and how the run ended, unless complete)."""
        text = _summary(self.pairs, len(self.written), len(self.skipped), len(self.failed))
        return text if self.status == "complete" else f"{text} ({self.status})"

    def to_dict(self) -> dict[str, Any]:
        """The JSON record: ``status``, ``summary``, ``rank``, ``world_size``, ``options``,
        ``model``, and the lists ``written`` (``{"pair", "size", "seconds", "total_seconds",
        "files"}``, file names relative to ``out_dir``, and ``"depth_left_out"`` where depth or a
        point cloud was written), ``skipped`` (``{"pair"}``) and ``failed``
        (``{"pair", "error", "seconds"}``)."""
        from ._version import __version__

        return {
            "status": self.status,
            "summary": self.summary(),
            "out_dir": str(self.out_dir),
            "rank": self.shard[0],
            "world_size": self.shard[1],
            "pairs": self.pairs,
            "started": self.started,
            "seconds": round(self.seconds, 3),
            "ltnet": __version__,
            "options": _jsonable(self.options),
            "model": _jsonable(self.model),
            "written": [
                {
                    "pair": p.pair.name,
                    "size": list(p.size),
                    "seconds": round(p.seconds, 4),
                    "total_seconds": round(p.total_seconds, 4),
                    "files": {kind: _relative(path, self.out_dir) for kind, path in p.files.items()},
                    **({} if p.depth_left_out is None else {"depth_left_out": p.depth_left_out}),
                }
                for p in self.written
            ],
            "skipped": [{"pair": pair.name} for pair in self.skipped],
            "failed": [{"pair": f.pair.name, "error": f.error, "seconds": round(f.seconds, 4)} for f in self.failed],
        }


class PredictionInterrupted(KeyboardInterrupt):
    """A KeyboardInterrupt (Ctrl-C) during :func:`predict_pairs`, carrying what was done.

    Attributes:
        report: the :class:`PredictionReport` up to the interruption (also written as JSON).
    """

    def __init__(self, report: PredictionReport) -> None:
        super().__init__(f"interrupted: {report.summary()}; the same call with resume=True continues")
        self.report = report


def _summary(pairs: int, written: int, skipped: int, failed: int) -> str:
    return f"{pairs} pair{'s' * (pairs != 1)}: {written} written, {skipped} skipped, {failed} failed"


def _relative(path: Path, folder: Path) -> str:
    try:
        return str(path.relative_to(folder))
    except ValueError:
        return str(path)


def _jsonable(value: Any) -> Any:
    """``value`` with paths as strings, tuples as lists and dataclasses as dicts."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _jsonable(dataclasses.asdict(value))
    if isinstance(value, Mapping):
        return {str(key): _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return [_jsonable(item) for item in value]
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if hasattr(value, "item"):  # numpy and torch scalars
        return value.item()
    return str(value)


def report_name(shard: tuple[int, int] | None = None) -> str:
    """The report's file name: :data:`REPORT_NAME`, or ``ltnet-predict.rank-K.json`` for the
    shard (K, N) of N > 1."""
    if shard is None or shard[1] == 1:
        return REPORT_NAME
    return f"ltnet-predict.rank-{shard[0]}.json"


def _check_shard(fn: str, shard: Any) -> tuple[int, int]:
    if shard is None:
        return (0, 1)
    expected = f"{fn}: shard must be (rank, world_size) with 0 <= rank < world_size"
    if not isinstance(shard, (tuple, list)) or len(shard) != 2:
        raise TypeError(f"{expected}, got {shard!r}")
    rank, world_size = shard
    if any(isinstance(n, bool) or not isinstance(n, int) for n in shard):
        raise TypeError(f"{expected} (ints), got {shard!r}")
    if not (world_size >= 1 and 0 <= rank < world_size):
        raise ValueError(f"{expected}, got {tuple(shard)}")
    return rank, world_size


def shard_pairs(pairs: Sequence[ImagePair], rank: int, world_size: int) -> list[ImagePair]:
    """The ``rank``-th of ``world_size`` contiguous blocks of ``pairs`` (their sizes differ by at
    most one): over the ranks, every pair is in exactly one block.

    Blocks rather than every N-th pair, so that a process runs consecutive frames of a sequence
    (what ``adapt_carry`` carries the weights along).

    Example:
        >>> [shard_pairs(["a", "b", "c", "d", "e"], rank, 2) for rank in (0, 1)]
        [['a', 'b'], ['c', 'd', 'e']]

    Raises:
        ValueError / TypeError: not 0 <= rank < world_size.
    """
    rank, world_size = _check_shard("shard_pairs", (rank, world_size))
    count = len(pairs)
    return list(pairs[rank * count // world_size : (rank + 1) * count // world_size])


def merge_reports(records: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One record for a sharded job from its ranks' records (:meth:`PredictionReport.to_dict`, or
    the ``ltnet-predict.rank-K.json`` files read back): the ``written``, ``skipped`` and
    ``failed`` lists joined in rank order, the worst status, the longest rank's seconds, and
    ``ranks``: each rank's status, counts and seconds.

    Raises:
        ValueError: no records.
    """
    if not records:
        raise ValueError("merge_reports: records must hold at least one rank's record, got none")
    records = sorted(records, key=lambda record: record["rank"])
    lists = {name: [entry for record in records for entry in record[name]] for name in ("written", "skipped", "failed")}
    pairs = sum(record["pairs"] for record in records)
    status = max((record["status"] for record in records), key=STATUSES.index)
    summary = _summary(pairs, *(len(lists[name]) for name in ("written", "skipped", "failed")))
    first = records[0]
    return {
        "status": status,
        "summary": summary if status == "complete" else f"{summary} ({status})",
        "out_dir": first["out_dir"],
        "world_size": first["world_size"],
        "pairs": pairs,
        "started": min(record["started"] for record in records),
        "seconds": max(record["seconds"] for record in records),
        "ltnet": first["ltnet"],
        "options": first["options"],
        "model": next((record["model"] for record in records if record["model"] is not None), None),
        "ranks": [
            {
                "rank": record["rank"],
                "status": record["status"],
                "summary": record["summary"],
                "seconds": record["seconds"],
                "report": report_name((record["rank"], record["world_size"])),
            }
            for record in records
        ],
        **lists,
    }


def _check(
    fn: str,
    pairs: Iterable[ImagePair],
    out_dir: PathLike,
    outputs: str | Iterable[str],
    calibration: Calibration | None,
) -> tuple[list[ImagePair], tuple[str, ...], Path]:
    """(pairs, output kinds, out_dir) checked, before any work."""
    pairs = check_pairs(pairs, fn)
    kinds = check_outputs(outputs, calibration, fn=fn)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise NotADirectoryError(f"{fn}: out_dir {out_dir} is a file, expected a folder")
    check_writable([out_dir / "probe"], fn)
    inputs = {path.parent.resolve() for pair in pairs for path in (pair.left, pair.right)}
    if out_dir.resolve() in inputs:
        raise ValueError(f"{fn}: out_dir must not be an input folder (its images would be overwritten): {out_dir}")
    return pairs, kinds, out_dir


def _wrong_matcher(fn: str, matcher: Any) -> TypeError:
    return TypeError(
        f"{fn}: matcher must be a StereoMatcher, a function returning one, or None, got "
        f"{type(matcher).__name__} (for a weights file, pass StereoMatcher(weights))"
    )


def _check_matcher(fn: str, matcher: MatcherLike) -> None:
    """A TypeError now, before any work, unless ``matcher`` can be or build a matcher."""
    if matcher is not None and not callable(getattr(matcher, "compute", None)) and not callable(matcher):
        raise _wrong_matcher(fn, matcher)


def _matcher(fn: str, matcher: MatcherLike) -> StereoMatcher:
    if matcher is None:
        return StereoMatcher()
    if not callable(getattr(matcher, "compute", None)):
        matcher = matcher()  # a factory (_check_matcher), called now that the inputs are checked
    if not callable(getattr(matcher, "compute", None)):
        raise _wrong_matcher(fn, matcher)
    return matcher


def _model_record(matcher: Any) -> dict[str, Any]:
    """What a report says about the matcher that ran."""
    network = getattr(matcher, "model", None)
    record = {"network": type(network).__name__ if network is not None else type(matcher).__name__}
    for name in ("trained", "max_disp", "precision", "precision_reason", "threads", "scale", "adapt_steps"):
        if hasattr(matcher, name):
            record[name] = getattr(matcher, name)
    return record


def _complete_pairs(pairs: Sequence[ImagePair], out_dir: Path, kinds: tuple[str, ...]) -> set[str]:
    """The names of the pairs whose every output file is in ``out_dir`` and not empty (one listing
    of the folder, so checking is cheap next to predicting)."""
    if not out_dir.is_dir():
        return set()
    with os.scandir(out_dir) as entries:
        present = {entry.name: entry for entry in entries}

    def complete(name: str) -> bool:
        entry = present.get(name)
        return entry is not None and entry.is_file() and entry.stat().st_size > 0

    return {
        pair.name
        for pair in pairs
        if all(complete(path.name) for path in output_paths(out_dir / pair.name, kinds).values())
    }


def _error_message(error: BaseException) -> str:
    text = str(error) or type(error).__name__
    return text if isinstance(error, (OSError, ValueError)) else f"{type(error).__name__}: {text}"


def _print_failure(failure: Failure) -> None:
    from tqdm import tqdm

    tqdm.write(f"predict_pairs: {failure.pair.name}: failed: {failure.error}", file=sys.stderr)  # not across a bar


def predict_pairs(
    pairs: Iterable[ImagePair],
    out_dir: PathLike,
    matcher: MatcherLike = None,
    outputs: str | Iterable[str] = DEFAULT_OUTPUTS,
    *,
    calibration: Calibration | None = None,
    vmax: float | None = None,
    ply_binary: bool = True,
    progress: bool = False,
    min_confidence: float | None = None,
    resume: bool = False,
    fail_fast: bool = False,
    shard: tuple[int, int] | None = None,
    on_failure: Callable[[Failure], None] | None = None,
    options: Mapping[str, Any] | None = None,
    depth_range: tuple[float, float] | None = None,
) -> PredictionReport:
    """Predict every pair and write its outputs to ``out_dir/<pair name><suffix>``, and the run
    report to ``out_dir/ltnet-predict.json``.

    The pairs, outputs and calibration are checked before the first pair runs; ``out_dir`` is
    created if needed, and the temporaries a killed run left there for this run's files are
    deleted. Every file is written whole or not at all.

    Args:
        pairs: the pairs, e.g. from :func:`ltnet.io.pairs.pair_folders`; names must be unique.
        out_dir: the output folder; not a folder that holds input images.
        matcher: the :class:`StereoMatcher` that runs them, or a function without arguments
            that builds one (called after the checks, and only when a pair is left to predict:
            a bad argument fails before the weights load). Default: None, ``StereoMatcher()``
            (the shipped weights, max_disp 192).
        outputs: names of :data:`ltnet.io.outputs.OUTPUT_KINDS`. Default: ``("png",)``.
        calibration: the cameras' :class:`~ltnet.io.calibration.Calibration`, needed for
            ``depth`` and ``ply`` (the same for every pair). Default: None.
        vmax: the disparity drawn with the last colour in ``png``; default: each image's 99th
            percentile.
        ply_binary: binary PLY, else ASCII. Default: True.
        progress: show a progress bar on stderr. Default: False.
        min_confidence: pixels whose confidence is below this are invalid in every output
            (see :mod:`ltnet.io.outputs`). Default: None.
        resume: skip the pairs whose output files (every kind asked for) are all in
            ``out_dir`` and not empty; the others are predicted, so the result is that of an
            uninterrupted run. Default: False (every pair is predicted, its files replaced).
        fail_fast: stop at the first pair that fails, raising its error (the report is written
            first). Default: False: the pair is reported (``on_failure``) and the run goes on.
            Either way the run stops at a write error that every pair would hit (a full disk,
            a read-only file system) and at an error that is not one of :data:`PAIR_ERRORS`
            (a bug).
        shard: (rank, world_size): do only the rank-th of world_size contiguous blocks of the
            pairs (:func:`shard_pairs`), and write the report as ``ltnet-predict.rank-K.json``.
            Default: None, every pair.
        on_failure: called with the :class:`Failure` of each pair as it fails. Default: None,
            one line on stderr, ``predict_pairs: NAME: failed: MESSAGE``.
        options: what the report records as the run's options (the command line gives its
            own). Default: None, this call's arguments.
        depth_range: (near, far) metres that ``depth`` and ``ply`` keep, instead of the
            calibration's ``depth_range`` (:meth:`~ltnet.io.calibration.Calibration.depth_limits`);
            each :class:`Prediction` counts the pixels left out. Default: None (the
            calibration's, else any depth; never below 1 px of disparity).

    Returns:
        the :class:`PredictionReport` (a sequence of the :class:`Prediction` of each pair
        written, in order; also written as JSON).

    Raises:
        ValueError / TypeError: an argument is invalid (the message names it).
        PredictionInterrupted: a KeyboardInterrupt; it carries the report (written first).
        OSError, DataFormatError, ...: with ``fail_fast``, the first pair's error; without it,
            a write error of the whole folder (see ``fail_fast``). The pairs before it are
            written and so is the report.
    """
    fn = "predict_pairs"
    pairs, kinds, out_dir = _check(fn, pairs, out_dir, outputs, calibration)
    check_min_confidence(fn, min_confidence)
    depth_range = check_depth_range(fn, depth_range)
    _check_matcher(fn, matcher)
    shard = _check_shard(fn, shard)
    recorded = (
        dict(options)
        if options is not None
        else {
            "outputs": list(kinds),
            "calibration": calibration,
            "vmax": vmax,
            "ply_binary": ply_binary,
            "min_confidence": min_confidence,
            "depth_range": depth_range,
            "resume": resume,
            "fail_fast": fail_fast,
        }
    )
    started, begin = datetime.now().astimezone().isoformat(timespec="seconds"), time.perf_counter()
    mine = shard_pairs(pairs, *shard)
    out_dir.mkdir(parents=True, exist_ok=True)
    own_files = {path.name for pair in mine for path in output_paths(out_dir / pair.name, kinds).values()}
    remove_partial_files(out_dir, own_files | {report_name(shard)})
    done = _complete_pairs(mine, out_dir, kinds) if resume else set()
    skipped = [pair for pair in mine if pair.name in done]
    todo = [pair for pair in mine if pair.name not in done]
    written: list[Prediction] = []
    failed: list[Failure] = []
    model = _model_record(matcher) if callable(getattr(matcher, "compute", None)) else None

    def report(status: str) -> PredictionReport:
        return PredictionReport(
            written,
            skipped,
            failed,
            status,
            len(mine),
            out_dir,
            shard,
            recorded,
            model,
            started,
            time.perf_counter() - begin,
        )

    bar = None
    try:
        if todo:
            matcher = _matcher(fn, matcher)
            model = _model_record(matcher)
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(mine), initial=len(skipped), desc="ltnet predict", unit="pair", file=sys.stderr)
        with_confidence = needs_confidence(kinds, min_confidence)
        for pair in todo:
            start = time.perf_counter()
            try:
                written.append(
                    _predict_pair(
                        pair,
                        matcher,
                        out_dir,
                        kinds,
                        with_confidence,
                        calibration=calibration,
                        vmax=vmax,
                        ply_binary=ply_binary,
                        min_confidence=min_confidence,
                        depth_range=depth_range,
                    )
                )
            except PAIR_ERRORS as error:
                failure = Failure(pair, _error_message(error), time.perf_counter() - start)
                failed.append(failure)
                if fail_fast or (isinstance(error, OSError) and error.errno in FOLDER_WIDE_ERRNOS):
                    raise
                (on_failure or _print_failure)(failure)
            if bar is not None:
                bar.update(1)
    except KeyboardInterrupt:
        interrupted = _saved(report("interrupted"), quietly=True)
        raise PredictionInterrupted(interrupted) from None
    except BaseException:
        _saved(report("stopped"), quietly=True)
        raise
    finally:
        if bar is not None:
            bar.close()
    return _saved(report("complete"))


def _predict_pair(
    pair: ImagePair,
    matcher: StereoMatcher,
    out_dir: Path,
    kinds: tuple[str, ...],
    with_confidence: bool,
    **write_options: Any,
) -> Prediction:
    """Read, predict and write one pair."""
    begin = time.perf_counter()
    left, right = read_pair(pair.left, pair.right)
    calibration = write_options["calibration"]
    if calibration is not None:
        calibration.for_size(*left.shape[:2])  # a calibration of another size fails before inference
    start = time.perf_counter()
    confidence = None
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", SwappedPairWarning)
        # Every pair of a folder is checked for swapped views (they may come from anywhere).
        every_pair = {"check_order": True} if isinstance(matcher, StereoMatcher) else {}
        if with_confidence:
            disparity, confidence = matcher.compute(left, right, return_confidence=True, **every_pair)
        else:
            disparity = matcher.compute(left, right, **every_pair)
    for warning in caught:
        if issubclass(warning.category, SwappedPairWarning):  # again, naming the pair
            warnings.warn(f"{pair.name}: {warning.message}", SwappedPairWarning, stacklevel=1)
        else:
            warnings.showwarning(warning.message, warning.category, warning.filename, warning.lineno)
    seconds = time.perf_counter() - start
    files = write_outputs(disparity, out_dir / pair.name, kinds, image=left, confidence=confidence, **write_options)
    return Prediction(pair, files, disparity.shape, seconds, time.perf_counter() - begin, files.depth_left_out)


def write_report(path: PathLike, record: Mapping[str, Any]) -> None:
    """Write a run's record (:meth:`PredictionReport.to_dict`, :func:`merge_reports`) as JSON,
    whole or not at all: indented, with one line per pair in ``written``, ``skipped`` and
    ``failed`` (a report of 50,000 pairs stays readable and greppable)."""
    lists = ("written", "skipped", "failed")
    head = json.dumps({key: value for key, value in record.items() if key not in lists}, indent=2)
    parts = [head[: head.rindex("}")].rstrip()]
    for name in (name for name in lists if name in record):
        entries = ",\n".join(f"    {json.dumps(entry)}" for entry in record[name])
        parts.append(f",\n  {json.dumps(name)}: [" + (f"\n{entries}\n  ]" if entries else "]"))
    with atomic_write(path) as temporary:
        temporary.write_text("".join(parts) + "\n}\n")


def _saved(report: PredictionReport, quietly: bool = False) -> PredictionReport:
    """``report`` with its ``path``, once written to ``out_dir``; ``quietly``: a write error
    leaves ``path`` None instead of raising (the run is already stopping on another error)."""
    path = report.out_dir / report_name(report.shard)
    try:
        write_report(path, report.to_dict())
    except OSError:
        if not quietly:
            raise
        return report
    return dataclasses.replace(report, path=path)


def predict_folder(
    left_dir: PathLike,
    right_dir: PathLike,
    out_dir: PathLike,
    matcher: MatcherLike = None,
    outputs: str | Iterable[str] = DEFAULT_OUTPUTS,
    *,
    calibration: Calibration | None = None,
    vmax: float | None = None,
    ply_binary: bool = True,
    progress: bool = False,
    min_confidence: float | None = None,
    resume: bool = False,
    fail_fast: bool = False,
    shard: tuple[int, int] | None = None,
    on_failure: Callable[[Failure], None] | None = None,
    depth_range: tuple[float, float] | None = None,
) -> PredictionReport:
    """Predict the same-named image pairs of two folders (``left_dir/x.png`` with
    ``right_dir/x.png``) and write ``out_dir/x.png`` and the other outputs asked for, and the
    run report ``out_dir/ltnet-predict.json``.

    Args:
        left_dir: the folder of left images.
        right_dir: the folder of right images (another folder); see
            :func:`ltnet.io.pairs.pair_folders`.
        out_dir: the output folder, created if needed; not ``left_dir`` or ``right_dir``.
        matcher: the :class:`StereoMatcher` to run, or a function without arguments that
            builds one. Default: None, ``StereoMatcher()`` (the shipped weights, max_disp 192).
            Either is built after the folders are checked.
        outputs: names of :data:`ltnet.io.outputs.OUTPUT_KINDS`: ``png``, ``npy``, ``pfm``,
            ``png16``, ``depth``, ``ply``, ``confidence``, ``confidence_npy``. Default: ``("png",)``.
        calibration: needed for ``depth`` and ``ply``, e.g.
            ``ltnet.io.calibration.read_calibration("calib.txt")``. Default: None.
        vmax: the disparity drawn with the last colour in ``png`` (e.g. ``matcher.max_disp``
            for colours comparable between images); default: each image's 99th percentile.
        ply_binary: binary PLY, else ASCII. Default: True.
        progress: show a progress bar on stderr. Default: False.
        min_confidence: pixels of lower confidence are invalid in every output. Default: None.
        resume, fail_fast, shard, on_failure: as in :func:`predict_pairs` (skip the pairs
            already written; stop at the first failure; do one block of the pairs; what to do
            as a pair fails). Default: False, False, None, a line on stderr.
        depth_range: (near, far) metres that ``depth`` and ``ply`` keep, instead of the
            calibration's; as in :func:`predict_pairs`. Default: None.

    Returns:
        the :class:`PredictionReport`: a sequence of the :class:`Prediction` of each pair
        written (its files, size and inference time) in file-name order, with the pairs
        skipped and failed.

    Raises:
        NotADirectoryError: a folder does not exist.
        ValueError / TypeError: an argument is invalid, the folders are the same, or no image
            has a partner (the message names it).
        PredictionInterrupted: a KeyboardInterrupt (the report, written, is its ``report``).
        OSError, DataFormatError: with ``fail_fast``, a pair's error.
    """
    return predict_pairs(
        pair_folders(left_dir, right_dir),
        out_dir,
        matcher,
        outputs,
        calibration=calibration,
        vmax=vmax,
        ply_binary=ply_binary,
        progress=progress,
        min_confidence=min_confidence,
        resume=resume,
        fail_fast=fail_fast,
        shard=shard,
        on_failure=on_failure,
        depth_range=depth_range,
    )
