"""Batch prediction that survives faults and scales out (ltnet.predict, ltnet.io.atomic,
``ltnet predict`` on folders): atomic outputs, keep going / fail fast, --resume, the run report,
shards and a two-process torchrun job, on OAK-D pairs of the stereodemo wheel at a quarter size."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from ltnet.cli import main
from ltnet.data.formats import DataFormatError
from ltnet.inference import StereoMatcher
from ltnet.io.atomic import PARTIAL_MARKER, atomic_write, partial_path, remove_partial_files
from ltnet.io.pairs import find_pairs
from ltnet.io.video import predict_video
from ltnet.predict import (
    Prediction,
    PredictionInterrupted,
    merge_reports,
    predict_folder,
    predict_pairs,
    shard_pairs,
)

# Four OAK-D scenes (grey 640x480), written at 160x120: in file-name order.
SCENES = ("cycles", "desk", "stairs", "toy")
SIZE = (160, 120)
MAX_DISP = 32
# The CLI options every run here shares: small, one thread, no progress bar.
CLI = ["--max-disp", str(MAX_DISP), "--threads", "1", "--save-npy", "-q"]
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def small_rig(oakd_dir, tmp_path_factory) -> Path:
    """A folder of the four scenes as x_left.png / x_right.png at a quarter size."""
    rig = tmp_path_factory.mktemp("oakd") / "rig"
    rig.mkdir()
    for scene in SCENES:
        for side in ("left", "right"):
            image = cv2.imread(str(oakd_dir / f"{scene}_{side}.png"), cv2.IMREAD_UNCHANGED)
            assert cv2.imwrite(str(rig / f"{scene}_{side}.png"), cv2.resize(image, SIZE, interpolation=cv2.INTER_AREA))
    return rig


@pytest.fixture
def rig(small_rig, tmp_path) -> Path:
    """A copy of the small rig this test may damage."""
    return Path(shutil.copytree(small_rig, tmp_path / "rig"))


@pytest.fixture(scope="module")
def matcher() -> StereoMatcher:
    return StereoMatcher(max_disp=MAX_DISP, threads=1)


def truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])


def outputs(folder: Path) -> dict[str, bytes]:
    """File name -> content of every prediction output in ``folder`` (reports and temporaries left out)."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if not p.name.startswith(("ltnet-predict", "."))}


def partials(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if PARTIAL_MARKER in p.name)


def written_names(report) -> list[str]:
    return [prediction.pair.name for prediction in report]


class TestAtomicWrite:
    def test_a_failed_rename_leaves_neither_the_file_nor_its_temporary(self, tmp_path, monkeypatch):
        def no_rename(src, dst):
            raise OSError(errno.EIO, "simulated rename failure")

        monkeypatch.setattr(os, "replace", no_rename)
        with pytest.raises(OSError, match="simulated"):
            with atomic_write(tmp_path / "a.npy") as temporary:
                np.save(temporary, np.zeros(3))
        assert list(tmp_path.iterdir()) == []

    def test_the_temporary_keeps_the_suffix_so_opencv_writes_the_format_asked_for(self, tmp_path):
        with atomic_write(tmp_path / "x_disp16.png") as temporary:
            assert temporary.parent == tmp_path and temporary.suffix == ".png" and PARTIAL_MARKER in temporary.name
            assert cv2.imwrite(str(temporary), np.full((4, 5), 513, np.uint16))
        assert cv2.imread(str(tmp_path / "x_disp16.png"), cv2.IMREAD_UNCHANGED).dtype == np.uint16

    def test_the_cleaner_removes_only_the_temporaries_of_the_files_named(self, tmp_path):
        for name in ("a.png", "b.npy"):
            partial_path(tmp_path / name).write_bytes(b"half")
        (tmp_path / ".a.png.notours.png").write_bytes(b"someone else's")
        assert [p.name for p in remove_partial_files(tmp_path, {"a.png"})][0].startswith(".a.png.")
        assert len(partials(tmp_path)) == 1
        assert len(remove_partial_files(tmp_path)) == 1
        assert sorted(p.name for p in tmp_path.iterdir()) == [".a.png.notours.png"]


class TestKeepGoing:
    def test_a_corrupt_pair_is_reported_and_the_good_ones_are_written(self, rig, matcher, tmp_path):
        truncate(rig / "desk_left.png")
        seen = []
        report = predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("png", "npy"), on_failure=seen.append)
        assert written_names(report) == ["cycles", "stairs", "toy"]
        assert [failure.pair.name for failure in report.failed] == ["desk"] and seen == report.failed
        assert "cannot decode" in report.failed[0].error and "desk_left.png" in report.failed[0].error
        assert report.status == "complete" and not report.ok
        assert report.summary() == "4 pairs: 3 written, 0 skipped, 1 failed"
        assert not any(name.startswith("desk") for name in outputs(tmp_path / "out"))
        for scene in ("cycles", "stairs", "toy"):
            assert np.load(tmp_path / "out" / f"{scene}.npy").shape == SIZE[::-1]

    def test_fail_fast_stops_at_the_first_failure_with_its_error(self, rig, matcher, tmp_path):
        truncate(rig / "desk_left.png")
        with pytest.raises(DataFormatError, match="desk_left.png"):
            predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("npy",), fail_fast=True)
        record = json.loads((tmp_path / "out" / "ltnet-predict.json").read_text())
        assert record["status"] == "stopped"
        assert [entry["pair"] for entry in record["written"]] == ["cycles"]  # stairs and toy never ran
        assert [entry["pair"] for entry in record["failed"]] == ["desk"]

    def test_the_command_names_the_failure_goes_on_and_exits_1(self, rig, tmp_path, capsys):
        truncate(rig / "stairs_right.png")
        out = tmp_path / "out"
        assert main(["predict", str(rig), "-o", str(out), *CLI]) == 1
        err = capsys.readouterr().err
        assert "ltnet predict: stairs: failed: read_image: cannot decode" in err
        assert "1 of 4 pairs failed (stairs)" in err and str(out / "ltnet-predict.json") in err
        assert sorted(outputs(out)) == [f"{s}.{k}" for s in ("cycles", "desk", "toy") for k in ("npy", "png")]
        assert main(["predict", str(rig), "-o", str(tmp_path / "ff"), *CLI, "--fail-fast"]) == 2
        assert "read_image: cannot decode" in capsys.readouterr().err
        assert sorted(outputs(tmp_path / "ff")) == ["cycles.npy", "cycles.png", "desk.npy", "desk.png"]

    def test_a_write_error_removes_its_temporary_and_a_full_disk_stops_the_run(
        self, rig, matcher, tmp_path, monkeypatch
    ):
        real_replace = os.replace
        failure = {"errno": errno.EIO}

        def replace(src, dst):
            if Path(dst).name.startswith("desk"):
                raise OSError(failure["errno"], os.strerror(failure["errno"]))
            real_replace(src, dst)

        monkeypatch.setattr(os, "replace", replace)
        report = predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("npy",))
        assert written_names(report) == ["cycles", "stairs", "toy"] and report.failed[0].pair.name == "desk"
        assert partials(tmp_path / "out") == []
        failure["errno"] = errno.ENOSPC  # every later pair would fail alike: stop
        with pytest.raises(OSError, match="No space left"):
            predict_pairs(find_pairs(rig), tmp_path / "full", matcher, ("npy",))
        record = json.loads((tmp_path / "full" / "ltnet-predict.json").read_text())
        assert record["status"] == "stopped" and [e["pair"] for e in record["written"]] == ["cycles"]


class TestResume:
    def test_resume_predicts_only_missing_or_empty_outputs_and_matches_a_full_run(self, rig, matcher, tmp_path):
        out = tmp_path / "out"
        predict_pairs(find_pairs(rig), out, matcher, ("png", "npy"))
        full = outputs(out)
        (out / "toy.npy").unlink()  # one kind missing
        (out / "stairs.png").write_bytes(b"")  # an empty file is not an output
        untouched = (out / "cycles.npy").stat().st_mtime_ns
        report = predict_pairs(find_pairs(rig), out, matcher, ("png", "npy"), resume=True)
        assert written_names(report) == ["stairs", "toy"]
        assert [pair.name for pair in report.skipped] == ["cycles", "desk"]
        assert (out / "cycles.npy").stat().st_mtime_ns == untouched
        assert outputs(out) == full

    def test_asking_for_another_kind_makes_the_pairs_incomplete(self, rig, matcher, tmp_path):
        predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("png",))
        report = predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("png", "npy"), resume=True)
        assert written_names(report) == list(SCENES) and report.skipped == []

    def test_a_finished_folder_loads_no_model(self, rig, matcher, tmp_path):
        predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("npy",))

        def no_model():
            raise AssertionError("the matcher was built with nothing to predict")

        report = predict_pairs(find_pairs(rig), tmp_path / "out", no_model, ("npy",), resume=True)
        assert len(report) == 0 and len(report.skipped) == 4 and report.model is None and report.ok

    def test_without_resume_every_pair_is_predicted_again(self, rig, matcher, tmp_path):
        predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("npy",))
        report = predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("npy",))
        assert written_names(report) == list(SCENES) and report.skipped == []

    def test_video_resume_is_refused_with_the_reason(self, tmp_path, capsys):
        for name in ("l.mp4", "r.mp4"):
            (tmp_path / name).write_bytes(b"")
        args = ["predict", "--video", str(tmp_path / "l.mp4"), str(tmp_path / "r.mp4"), "-o", str(tmp_path / "d.mp4")]
        assert main([*args, "--resume"]) == 2
        assert "--resume does not apply to --video: a video file cannot be appended to" in capsys.readouterr().err

    def test_an_interrupted_video_leaves_no_video(self, small_rig, tmp_path):
        frames = [cv2.imread(str(small_rig / f"{scene}_left.png")) for scene in SCENES]
        video = tmp_path / "in.mp4"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, SIZE)
        for frame in frames:
            writer.write(frame)
        writer.release()

        class InterruptedAtFrame3:
            max_disp = MAX_DISP
            calls = 0

            def compute(self, left, right):
                self.calls += 1
                if self.calls == 3:
                    raise KeyboardInterrupt
                return left[..., 0].astype(np.float32) / 8

        with pytest.raises(KeyboardInterrupt):
            predict_video(video, video, tmp_path / "out" / "d.mp4", InterruptedAtFrame3(), npy_dir=tmp_path / "npy")
        assert list((tmp_path / "out").iterdir()) == []  # neither d.mp4 nor its temporary
        assert sorted(p.name for p in (tmp_path / "npy").iterdir()) == ["000000.npy", "000001.npy"]


# Run in a fresh interpreter: `ltnet predict ARGS`, killed (os._exit, no clean-up runs) at the
# KILL_AT-th rename of a temporary, i.e. after that file is written and before it has its name.
KILLED_RUN = """
import os, sys
from ltnet.io.atomic import PARTIAL_MARKER
from ltnet.cli import main
kill_at, renames, real_replace = int(sys.argv[1]), [], os.replace
def replace(src, dst):
    if PARTIAL_MARKER in os.fspath(src):
        renames.append(dst)
        if len(renames) == kill_at:
            os._exit(137)
    real_replace(src, dst)
os.replace = replace
sys.exit(main(sys.argv[2:]))
"""


class TestKill:
    def test_a_kill_before_a_rename_leaves_no_partial_file_and_resume_completes_the_run(self, rig, tmp_path):
        reference, out = tmp_path / "reference", tmp_path / "out"
        assert main(["predict", str(rig), "-o", str(reference), *CLI]) == 0
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        # Renames 1, 2: cycles.png, cycles.npy; the 3rd, desk.png, never happens.
        command = [sys.executable, "-c", KILLED_RUN, "3", "predict", str(rig), "-o", str(out), *CLI]
        killed = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)
        assert killed.returncode == 137, killed.stderr
        assert sorted(outputs(out)) == ["cycles.npy", "cycles.png"]  # desk.png is not there, half or whole
        assert len(partials(out)) == 1 and partials(out)[0].startswith(".desk.png.")
        assert cv2.imread(str(out / "cycles.png")) is not None and np.load(out / "cycles.npy").shape == SIZE[::-1]

        assert main(["predict", str(rig), "-o", str(out), *CLI, "--resume"]) == 0
        assert partials(out) == []
        record = json.loads((out / "ltnet-predict.json").read_text())
        assert [entry["pair"] for entry in record["skipped"]] == ["cycles"]
        assert [entry["pair"] for entry in record["written"]] == ["desk", "stairs", "toy"]
        assert outputs(out) == outputs(reference)


class TestReport:
    def test_the_json_report_is_the_record_predict_folder_returns(self, small_rig, matcher, tmp_path):
        for side in ("left", "right"):
            (tmp_path / side).mkdir()
            for scene in SCENES[:2]:
                shutil.copy(small_rig / f"{scene}_{side}.png", tmp_path / side / f"{scene}.png")
        out = tmp_path / "out"
        report = predict_folder(tmp_path / "left", tmp_path / "right", out, matcher, ("png", "npy"))
        assert report.path == out / "ltnet-predict.json"
        record = json.loads(report.path.read_text())
        assert record == json.loads(json.dumps(report.to_dict()))
        assert record["status"] == "complete" and record["rank"] == 0 and record["world_size"] == 1
        assert record["options"]["outputs"] == ["png", "npy"] and record["options"]["resume"] is False
        assert record["model"]["network"] == "LTNet" and record["model"]["max_disp"] == MAX_DISP
        assert record["model"]["precision"] == matcher.precision
        first = record["written"][0]
        assert first["pair"] == "cycles" and first["size"] == list(SIZE[::-1])
        assert first["files"] == {"png": "cycles.png", "npy": "cycles.npy"}
        assert 0 < first["seconds"] <= first["total_seconds"]
        assert record["skipped"] == [] and record["failed"] == []
        # The report is a sequence of the Predictions written, as the list returned before it.
        assert len(report) == 2 and isinstance(report[0], Prediction) and report[1].files["npy"] == out / "desk.npy"

    def test_an_interruption_writes_the_report_and_says_how_to_go_on(self, rig, matcher, tmp_path, monkeypatch):
        real_compute = matcher.compute
        calls = []

        def compute(*args, **kwargs):
            calls.append(1)
            if len(calls) == 2:
                raise KeyboardInterrupt
            return real_compute(*args, **kwargs)

        monkeypatch.setattr(matcher, "compute", compute)
        with pytest.raises(PredictionInterrupted, match="resume=True continues") as stop:
            predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("npy",))
        assert stop.value.report.status == "interrupted" and written_names(stop.value.report) == ["cycles"]
        record = json.loads((tmp_path / "out" / "ltnet-predict.json").read_text())
        assert (
            record["status"] == "interrupted"
            and record["summary"] == "4 pairs: 1 written, 0 skipped, 0 failed (interrupted)"
        )


class TestShards:
    @pytest.mark.parametrize("count", [0, 1, 5, 12])
    @pytest.mark.parametrize("world_size", [1, 2, 3, 7])
    def test_every_pair_is_in_exactly_one_contiguous_shard(self, count, world_size):
        pairs = [f"p{i:02d}" for i in range(count)]
        shards = [shard_pairs(pairs, rank, world_size) for rank in range(world_size)]
        assert [pair for shard in shards for pair in shard] == pairs
        assert max(map(len, shards)) - min(map(len, shards)) <= 1

    def test_a_shard_outside_the_world_is_refused(self, rig, matcher, tmp_path):
        with pytest.raises(
            ValueError, match=r"shard must be \(rank, world_size\) with 0 <= rank < world_size, got \(2, 2\)"
        ):
            predict_pairs(find_pairs(rig), tmp_path / "out", matcher, shard=(2, 2))
        assert not (tmp_path / "out").exists()

    def test_a_shard_writes_its_block_and_its_own_report(self, rig, matcher, tmp_path):
        report = predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("npy",), shard=(1, 2))
        assert written_names(report) == ["stairs", "toy"] and report.path.name == "ltnet-predict.rank-1.json"
        assert sorted(outputs(tmp_path / "out")) == ["stairs.npy", "toy.npy"]

    def test_the_shard_option_predicts_its_block_and_refuses_one_outside(self, rig, tmp_path, capsys):
        out = tmp_path / "out"
        assert main(["predict", str(rig), "-o", str(out), *CLI, "--shard", "0/2"]) == 0
        assert sorted(outputs(out)) == ["cycles.npy", "cycles.png", "desk.npy", "desk.png"]
        assert json.loads((out / "ltnet-predict.rank-0.json").read_text())["world_size"] == 2
        assert not (out / "ltnet-predict.json").exists()
        with pytest.raises(SystemExit):
            main(["predict", str(rig), "-o", str(out), "--shard", "2/2"])
        assert "argument --shard: expected K/N with 0 <= K < N (e.g. 0/4), got '2/2'" in capsys.readouterr().err

    def test_merged_reports_join_the_ranks_in_order(self, rig, matcher, tmp_path):
        records = [
            predict_pairs(find_pairs(rig), tmp_path / "out", matcher, ("npy",), shard=(rank, 2)).to_dict()
            for rank in (1, 0)
        ]
        job = merge_reports(records)
        assert [entry["pair"] for entry in job["written"]] == list(SCENES)
        assert job["summary"] == "4 pairs: 4 written, 0 skipped, 0 failed" and len(job["ranks"]) == 2

    def test_two_processes_under_torchrun_write_every_pair_once(self, rig, matcher, tmp_path):
        out = tmp_path / "out"
        # One pair done before the job: with --resume no rank redoes it.
        predict_pairs(find_pairs(rig)[:1], out, matcher, ("png", "npy"))
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        command = [
            sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
            "-m", "ltnet", "predict", str(rig), "-o", str(out), "--max-disp", str(MAX_DISP), "--save-npy", "-q",
            "--resume",
        ]  # fmt: skip
        job = subprocess.run(command, capture_output=True, text=True, env=env, timeout=300, cwd=REPO)
        assert job.returncode == 0, job.stderr[-3000:]
        ranks = [json.loads((out / f"ltnet-predict.rank-{rank}.json").read_text()) for rank in (0, 1)]
        assert [(r["rank"], r["world_size"], r["status"]) for r in ranks] == [(0, 2, "complete"), (1, 2, "complete")]
        # Rank 0 has cycles (done) and desk, rank 1 stairs and toy; each pair written once.
        assert [[e["pair"] for e in r["written"]] for r in ranks] == [["desk"], ["stairs", "toy"]]
        assert [[e["pair"] for e in r["skipped"]] for r in ranks] == [["cycles"], []]
        merged = json.loads((out / "ltnet-predict.json").read_text())
        assert merged["summary"] == "4 pairs: 3 written, 1 skipped, 0 failed" and merged["world_size"] == 2
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        assert ranks[0]["options"]["threads"] == max(1, cores // 2)  # --threads omitted: cores / local ranks
        assert sorted(outputs(out)) == [f"{s}.{k}" for s in SCENES for k in ("npy", "png")]
        assert partials(out) == []
