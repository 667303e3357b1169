"""Training end to end on a tiny fixed set: the CLI commands, resume, DDP, distillation,
cross-validation, evaluation, configuration and schedules.

Everything runs the real LTNet at 64 x 128, max_disp 32, batch 1, one thread, for a few steps.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from ltnet.cli.cross_validate import add_cross_validate_parser
from ltnet.cli.distill import add_distill_parser
from ltnet.cli.evaluate import add_evaluate_parser
from ltnet.cli.teacher_labels import add_teacher_labels_parser
from ltnet.cli.train import add_train_parser
from ltnet.data.formats import write_pfm
from ltnet.data.synthetic import SyntheticConfig, SyntheticStereo
from ltnet.model import LTNet
from ltnet.model.loading import load_saved
from ltnet.train.checkpoints import TRAIN_CHECKPOINT_FORMAT, find_resume_checkpoint
from ltnet.train.config import SCHEDULES, make_config, make_distill_config
from ltnet.train.distill import TeacherLabelDataset, label_path
from ltnet.train.evaluate import build_eval_dataset, evaluate_model
from ltnet.train.schedules import make_lr_lambda
from ltnet.train.trainer import _StopRequest, build_model

HEIGHT, WIDTH, MAX_DISP = 64, 128, 32
PAIRS = 3
# LTNet's parameters by state_dict prefix, for comparing bf16 and fp32 gradients.
BF16_GRADIENT_GROUPS = {
    "backbone": ("feature", "feature_up", "stem_2", "stem_4"),
    "matching": ("conv", "desc", "corr_stem", "semantic", "agg"),
    "aggregation": ("hourglass_fusion", "mid_8x", "mid_16x"),
    "refinement": ("consis_refinement", "spx", "spx_2", "spx_4", "refinement"),
}
# Scene disparities stay below max_disp, so every pixel is supervised.
SCENE_MAX_DISP = 24.0


def run_cli(argv: list[str]) -> int:
    """``ltnet <argv>`` through a parser holding only this package's commands."""
    parser = argparse.ArgumentParser(prog="ltnet")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for add in (
        add_train_parser,
        add_evaluate_parser,
        add_distill_parser,
        add_teacher_labels_parser,
        add_cross_validate_parser,
    ):
        add(subparsers)
    args = parser.parse_args([str(a) for a in argv])
    return args.handler(args)


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    """Three synthetic 64 x 128 pairs as PNG + PFM files, a list file and water masks."""
    root = tmp_path_factory.mktemp("data")
    # textures=(): procedural textures only (no scikit-image images to load).
    generator = SyntheticStereo(SyntheticConfig(height=HEIGHT, width=WIDTH, max_disp=SCENE_MAX_DISP), textures=())
    lines = []
    (root / "water").mkdir()
    for i in range(PAIRS):
        pair = generator.generate((7, i))
        for view in ("left", "right"):
            rgb = np.rint(pair[view] * 255).astype(np.uint8)
            cv2.imwrite(str(root / f"{view}{i}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        write_pfm(root / f"disp{i}.pfm", pair["disp"])
        water = np.zeros((HEIGHT, WIDTH), np.uint8)
        water[-8:] = 255  # the bottom rows are "water"
        cv2.imwrite(str(root / "water" / f"left{i}.png"), water)
        lines.append(f"left{i}.png right{i}.png disp{i}.pfm")
    (root / "train.txt").write_text("\n".join(lines) + "\n")
    return root


def tiny(data: Path) -> list[str]:
    """The interface's options on the tiny set; crop = the full frame and no photometric
    augmentation, so the set is fixed."""
    return [
        "--dataset",
        "list",
        "--list",
        data / "train.txt",
        "--data-root",
        data,
        "--batch-size",
        "1",
        "--crop",
        HEIGHT,
        WIDTH,
        "--max-disp",
        MAX_DISP,
        "--threads",
        "1",
        "--no-progress",
        "--no-jitter",
        "--occlusion-prob",
        "0",
    ]


def weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def assert_same_weights(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    different = [k for k in a if not torch.equal(a[k], b[k])]
    assert not different, f"{len(different)} tensors differ, e.g. {different[:3]}"


def log_rows(path: Path) -> list[dict[str, str]]:
    import csv

    with open(path, newline="") as file:
        return list(csv.DictReader(file))


@pytest.fixture(scope="module")
def trained(data, tmp_path_factory) -> Path:
    """``ltnet train`` for 4 steps: last.pt at 2 and 4, snapshots at 1..4 (the newest 3 kept)."""
    out = tmp_path_factory.mktemp("run")
    code = run_cli(
        [
            "train",
            *tiny(data),
            "--steps",
            "4",
            "--out",
            out,
            "--log-every",
            "1",
            "--checkpoint-every",
            "2",
            "--snapshot-every",
            "1",
            "--keep-snapshots",
            "3",
        ]
    )
    assert code == 0
    return out


class TestTrain:
    def test_leaves_checkpoints_logs_and_loadable_weights(self, trained):
        for name in (
            "last.pt",
            "final.pt",
            "step_00000002.pt",
            "step_00000004.pt",
            "log.csv",
            "config.json",
            "summary.json",
        ):
            assert (trained / name).is_file(), name
        assert sorted(p.name for p in trained.glob("step_*.pt")) == [f"step_0000000{i}.pt" for i in (2, 3, 4)]
        state = torch.load(trained / "last.pt", map_location="cpu", weights_only=True)
        assert state["format"] == TRAIN_CHECKPOINT_FORMAT and state["step"] == 4
        assert {"optimizer", "scheduler", "rng", "config"} <= state.keys()
        summary = json.loads((trained / "summary.json").read_text())
        assert summary["completed"] and summary["step"] == 4

        model = load_saved(trained / "final.pt")
        assert model.max_disp == MAX_DISP
        assert_same_weights(model.state_dict(), state["state_dict"])

    def test_few_steps_lower_the_loss_on_a_tiny_fixed_set(self, data, trained):
        rows = log_rows(trained / "log.csv")
        assert [int(r["step"]) for r in rows] == [1, 2, 3, 4]
        assert float(rows[-1]["loss"]) < float(rows[0]["loss"])
        # The same set scored with the initial (seeded) and the trained weights.
        config = make_config(
            overrides={
                "dataset": "list",
                "list_file": str(data / "train.txt"),
                "data_root": str(data),
                "steps": 4,
                "batch_size": 1,
                "crop": (HEIGHT, WIDTH),
                "max_disp": MAX_DISP,
            }
        )
        dataset = build_eval_dataset("list", str(data), str(data / "train.txt"))
        before = evaluate_model(build_model(config), dataset).mean["epe"]

        after = evaluate_model(load_saved(trained / "final.pt"), dataset).mean["epe"]
        assert after < 0.8 * before

    @pytest.mark.bf16_training
    def test_bf16_gradients_follow_fp32(self, data):
        """One training step's gradients under bf16 autocast against fp32: the same weights
        (the shipped ones, at max_disp 32), the same batch (two of the tiny set's pairs).

        Why not losses after a few steps from the seeded initialisation: there the soft
        argmin's top-2 bins are near-ties at every pixel and bf16 rounding decides which ones
        win, so the bf16 gradient of everything before the cost volume is uncorrelated with
        fp32's (cosine -0.12 to 0.34, measured on an AVX2 EPYC) and Adam's first steps, which move every weight by about
        lr * sign(gradient), take the two runs apart: on a Zen 4 EPYC one loss of four was
        20 % off, on an AMX Xeon within 3 %, as the rounding of each ISA happens to fall.

        The bounds: from trained weights, per layer group, cosine >= 0.85 and norm ratio
        (bf16 / fp32) in [0.6, 1.67]; the losses within 5 %. Measured on an AVX2 EPYC (bf16
        emulated by ATen's kernels, which round operands and outputs to bf16 and sum in fp32
        as oneDNN's native ones do), over 8 batches of 2 pairs (6 synthetic, 2 of this set), at ATen's
        AVX2 and (with oneDNN at SSE41) default levels: cosine 0.943-0.998, ratio 0.83-1.28,
        losses within 0.9 %. The norm is the noisier measure: a few pixels whose top-2 bins
        change carry much of it (one pair alone: ratio 0.55-1.17, hence two). The bounds leave
        about twice the measured spread for the other ISAs' rounding, and fail if bf16
        autocast breaks: zero or NaN gradients, a wrong sign or scale, autocast not running.
        """
        from torch.utils.data import default_collate

        import ltnet.model.loading
        from ltnet.model import load_model
        from ltnet.train.data import build_train_dataset
        from ltnet.train.objectives import SupervisedObjective

        if not ltnet.model.loading.default_weights_available():
            pytest.skip("no shipped default weights (random weights have no meaningful gradient direction)")
        config = make_config(
            overrides={
                "dataset": "list",
                "list_file": str(data / "train.txt"),
                "data_root": str(data),
                "steps": 1,
                "batch_size": 2,
                "crop": (HEIGHT, WIDTH),
                "max_disp": MAX_DISP,
                "jitter": False,
                "occlusion_prob": 0.0,
            }
        )
        dataset = build_train_dataset(config)
        batch = default_collate([dataset[0], dataset[1]])
        start = load_model(None, max_disp=MAX_DISP)
        assert {n.split(".")[0] for n, _ in start.named_parameters()} == set().union(*BF16_GRADIENT_GROUPS.values())

        def gradients(precision: str) -> tuple[float, dict[str, torch.Tensor]]:
            model = copy.deepcopy(start).train()
            loss, _ = SupervisedObjective(MAX_DISP, precision=precision)(model, batch)
            loss.backward()
            groups = {}
            for group, modules in BF16_GRADIENT_GROUPS.items():
                grads = [
                    (p.grad if p.grad is not None else torch.zeros_like(p)).flatten()
                    for n, p in model.named_parameters()
                    if n.split(".")[0] in modules
                ]
                groups[group] = torch.cat(grads).double()
            return float(loss.detach()), groups

        loss_fp32, fp32 = gradients("fp32")
        loss_bf16, bf16 = gradients("bf16")
        assert loss_bf16 != loss_fp32 and abs(loss_bf16 - loss_fp32) < 0.05 * loss_fp32  # the forward ran in bf16
        for group in BF16_GRADIENT_GROUPS:
            a, b = fp32[group], bf16[group]
            assert torch.isfinite(b).all(), group
            assert not torch.equal(a, b), group
            cosine = float(a @ b / (a.norm() * b.norm()))
            ratio = float(b.norm() / a.norm())
            assert cosine >= 0.85 and 0.6 <= ratio <= 1.67, f"{group}: cosine {cosine:.4f}, norm ratio {ratio:.3f}"

    def test_resume_from_a_snapshot_reproduces_the_run(self, data, trained, tmp_path):
        (tmp_path / "step_00000002.pt").write_bytes((trained / "step_00000002.pt").read_bytes())
        code = run_cli(["train", *tiny(data), "--steps", "4", "--out", tmp_path, "--log-every", "1", "--resume"])
        assert code == 0
        assert_same_weights(weights(tmp_path / "final.pt"), weights(trained / "final.pt"))
        resumed = log_rows(tmp_path / "log.csv")
        assert [r["step"] for r in resumed] == ["3", "4"]
        original = log_rows(trained / "log.csv")[2:]
        assert [r["loss"] for r in resumed] == [r["loss"] for r in original]

    def test_resume_skips_a_truncated_last_checkpoint(self, trained, tmp_path):
        (tmp_path / "last.pt").write_bytes((trained / "last.pt").read_bytes()[:1000])
        (tmp_path / "step_00000002.pt").write_bytes((trained / "step_00000002.pt").read_bytes())
        with pytest.warns(UserWarning, match="skipping"):
            path, state = find_resume_checkpoint(tmp_path)
        assert path.name == "step_00000002.pt" and state["step"] == 2
        assert find_resume_checkpoint(tmp_path / "nothing") is None

    def test_synthetic_data_with_imagenet_init_and_validation(self, shared_dir, tmp_path):
        imagenet = shared_dir / "weights" / "mobilenet_v2-b0353104.pth"
        if not imagenet.is_file():
            pytest.skip(f"no {imagenet}")
        code = run_cli(
            [
                "train",
                "--dataset",
                "synthetic",
                "--steps",
                "1",
                "--batch-size",
                "1",
                "--crop",
                HEIGHT,
                WIDTH,
                "--max-disp",
                MAX_DISP,
                "--threads",
                "1",
                "--no-progress",
                "--out",
                tmp_path,
                "--init-imagenet",
                imagenet,
                "--val-dataset",
                "synthetic",
                "--val-limit",
                "1",
                "--dataset-arg",
                "textures=[]",
                "--val-dataset-arg",
                "textures=[]",
            ]
        )
        assert code == 0
        assert (tmp_path / "best.pt").is_file()
        assert log_rows(tmp_path / "val.csv")[0]["images"] == "1"

    def test_rejects_a_crop_narrower_than_max_disp(self, data, tmp_path):
        with pytest.raises(ValueError, match="--crop width"):
            run_cli(["train", *tiny(data), "--steps", "1", "--crop", "64", "32", "--max-disp", "64", "--out", tmp_path])


class TestEvaluate:
    @pytest.mark.parametrize("checkpoint", ["final.pt", "last.pt"])
    def test_prints_the_metrics_table(self, data, trained, tmp_path, capsys, checkpoint):
        report = tmp_path / "eval.json"
        code = run_cli(
            [
                "evaluate",
                "--dataset",
                "list",
                "--list",
                data / "train.txt",
                "--data-root",
                data,
                "--weights",
                trained / checkpoint,
                "--max-disp",
                MAX_DISP,
                "--per-image",
                "--json",
                report,
                "--threads",
                "1",
            ]
        )
        assert code == 0
        table = capsys.readouterr().out
        for title in ("EPE px", ">1px %", ">2px %", ">3px %", "D1 %", "left0", f"mean ({PAIRS} pairs)"):
            assert title in table
        result = json.loads(report.read_text())
        assert len(result["per_image"]) == PAIRS and result["mean"]["images"] == PAIRS


@pytest.mark.skipif(not torch.distributed.is_available(), reason="torch.distributed is not available")
def test_ddp_two_processes_on_cpu_end_with_identical_weights(data, tmp_path):
    script = tmp_path / "ddp_train.py"
    script.write_text(
        textwrap.dedent("""
        import argparse, os, sys
        import torch
        from ltnet.cli.train import add_train_parser
        from ltnet.cli.training import config_from_args
        from ltnet.train.trainer import Trainer

        parser = argparse.ArgumentParser()
        add_train_parser(parser.add_subparsers(dest="command"))
        args = parser.parse_args(["train", *sys.argv[1:]])
        trainer = Trainer(config_from_args(args))
        summary = trainer.fit()
        assert summary["world_size"] == 2, summary
        torch.save(trainer.model.state_dict(), os.path.join(trainer.config.out, f"rank{trainer.dist.rank}.pt"))
        trainer.close()
    """)
    )
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    out = tmp_path / "out"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc_per_node",
        "2",
        "--master_addr",
        "127.0.0.1",
        "--master_port",
        str(port),
        str(script),
        *map(str, tiny(data)),
        "--steps",
        "2",
        "--out",
        str(out),
    ]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr[-3000:]
    rank0 = torch.load(out / "rank0.pt", weights_only=True)
    rank1 = torch.load(out / "rank1.pt", weights_only=True)
    assert_same_weights(rank0, rank1)
    assert_same_weights(rank0, weights(out / "final.pt"))
    assert json.loads((out / "summary.json").read_text())["world_size"] == 2


class TestDistill:
    def test_sgbm_labels_then_both_stages(self, data, tmp_path):
        labels = tmp_path / "labels"
        code = run_cli(
            [
                "teacher-labels",
                "--dataset",
                "list",
                "--list",
                data / "train.txt",
                "--data-root",
                data,
                "--teacher",
                "sgbm",
                "--out",
                labels,
                "--max-disp",
                MAX_DISP,
                "--water-masks",
                data / "water",
            ]
        )
        assert code == 0
        from ltnet.data.formats import read_pfm

        label = read_pfm(label_path(labels, "left0"))
        assert label.shape == (HEIGHT, WIDTH)
        assert np.isinf(label[-8:]).all()  # water removed
        assert np.isfinite(label).mean() > 0.1

        out = tmp_path / "distill"
        code = run_cli(
            [
                "distill",
                *tiny(data),
                "--teacher-labels",
                labels,
                "--stage1-steps",
                "1",
                "--stage2-steps",
                "1",
                "--out",
                out,
            ]
        )
        assert code == 0
        stage2 = json.loads((out / "stage2" / "config.json").read_text())["config"]
        assert stage2["lr"] == pytest.approx(1e-4)
        assert stage2["init_weights"] == str(out / "stage1" / "final.pt")
        assert (out / "stage2" / "final.pt").is_file()
        stage1_weights, stage2_weights = weights(out / "stage1" / "final.pt"), weights(out / "stage2" / "final.pt")
        assert any(not torch.equal(stage1_weights[k], stage2_weights[k]) for k in stage1_weights)

    def test_teacher_labels_from_a_checkpoint_and_from_a_callable(self, data, trained, tmp_path, monkeypatch):
        from ltnet.data.datasets import build_dataset
        from ltnet.train.distill import generate_teacher_labels, make_teacher

        dataset = build_dataset("list", root=data, list_file=data / "train.txt")
        counts = generate_teacher_labels(
            dataset, tmp_path / "ltnet", make_teacher(str(trained / "final.pt"), max_disp=MAX_DISP)
        )
        assert counts == {"written": PAIRS, "skipped": 0}
        assert generate_teacher_labels(dataset, tmp_path / "ltnet", make_teacher("sgbm"))["skipped"] == PAIRS
        (tmp_path / "my_teacher.py").write_text(
            "import numpy as np\n"
            "def constant(left, right, max_disp):\n"
            "    return np.full(left.shape[:2], max_disp / 4, np.float32)\n"
        )
        monkeypatch.syspath_prepend(str(tmp_path))
        generate_teacher_labels(dataset, tmp_path / "fn", make_teacher("my_teacher:constant", max_disp=MAX_DISP))
        from ltnet.data.formats import read_pfm

        assert np.all(read_pfm(label_path(tmp_path / "fn", "left1")) == MAX_DISP / 4)
        with pytest.raises(ValueError, match="--teacher"):
            make_teacher("no_such_module:f")

    def test_label_dataset_replaces_ground_truth_and_removes_water(self, data, tmp_path):
        from ltnet.data.datasets import build_dataset

        base = build_dataset("list", root=data, list_file=data / "train.txt")
        for i in range(PAIRS):
            write_pfm(label_path(tmp_path, f"left{i}"), np.full((HEIGHT, WIDTH), 5.0, np.float32))
        sample = TeacherLabelDataset(base, tmp_path, water_masks=data / "water")[0]
        assert torch.all(sample["disp"][0, :-8] == 5.0)
        assert not sample["valid"][0, -8:].any() and sample["valid"][0, :-8].all()
        assert "disp_right" not in sample

    def test_missing_label_is_named(self, data, tmp_path):
        from ltnet.data.datasets import build_dataset

        base = build_dataset("list", root=data, list_file=data / "train.txt")
        with pytest.raises(FileNotFoundError, match="left0"):
            TeacherLabelDataset(base, tmp_path)


def test_cross_validation_trains_each_fold_and_averages(data, tmp_path, capsys):
    code = run_cli(["cross-validate", *tiny(data), "--steps", "1", "--folds", "2", "--out", tmp_path])
    assert code == 0
    table = capsys.readouterr().out
    assert "fold 1" in table and "fold 2" in table and "mean (2 folds)" in table
    result = json.loads((tmp_path / "cross_validation.json").read_text())
    assert len(result["folds"]) == 2
    held_out = [fold["mean"]["images"] for fold in result["folds"]]
    assert sorted(held_out) == [1, 2] and result["mean"]["images"] == PAIRS
    epes = [fold["mean"]["epe"] for fold in result["folds"]]
    assert result["mean"]["epe"] == pytest.approx(sum(epes) / 2)


class TestConfig:
    def test_command_line_wins_over_the_toml_file(self, tmp_path):
        toml = tmp_path / "run.toml"
        toml.write_text(
            textwrap.dedent(
                f"""
            dataset = "synthetic"
            steps = 10
            batch-size = 4
            crop = [64, 128]
            max_disp = 32
            [dataset_args]
            natural_prob = 0.0
            [distill]
            teacher_labels = "{tmp_path}"
            stage2_lr = 2e-4
        """
            )
        )
        config = make_config(toml, {"steps": 3})
        assert (config.steps, config.batch_size, config.crop, config.dataset_args) == (
            3,
            4,
            (64, 128),
            {"natural_prob": 0.0},
        )
        distill = make_distill_config(toml)
        assert distill.stage2_lr == 2e-4 and distill.stage_length(1) == {"steps": None, "epochs": 300}

    def test_bad_precision_is_named(self):
        with pytest.raises(ValueError, match="--precision must be one of"):
            make_config(overrides={"dataset": "synthetic", "steps": 1, "precision": "fp16"})

    def test_unknown_option_is_named(self, tmp_path):
        toml = tmp_path / "bad.toml"
        toml.write_text('dataset = "synthetic"\nstep = 3\n')
        with pytest.raises(ValueError, match="unknown option 'step'"):
            make_config(toml)

    def test_sceneflow_schedule_halves_after_epochs_10_14_18_22_26(self):
        config = make_config(
            overrides={"dataset": "synthetic", "schedule": "sceneflow", "crop": (64, 128), "max_disp": 32}
        )
        assert config.schedule_value("epochs") == SCHEDULES["sceneflow"]["epochs"] == 32
        factor = make_lr_lambda(config, steps_per_epoch=3, total_steps=96)
        assert [factor(s) for s in (0, 29, 30, 41, 42, 78)] == [1, 1, 0.5, 0.5, 0.25, 0.5**5]

    def test_usvinland_schedule_divides_by_ten_after_epoch_300(self):
        config = make_config(
            overrides={"dataset": "synthetic", "schedule": "usvinland", "crop": (64, 128), "max_disp": 32}
        )
        factor = make_lr_lambda(config, steps_per_epoch=2, total_steps=1200)
        assert (factor(599), factor(600)) == (1.0, pytest.approx(0.1))

    def test_cosine_schedule_with_warmup_ends_at_min_lr(self):
        config = make_config(
            overrides={
                "dataset": "synthetic",
                "schedule": "cosine",
                "steps": 100,
                "warmup_steps": 10,
                "min_lr": 1e-4,
                "crop": (64, 128),
                "max_disp": 32,
            }
        )
        factor = make_lr_lambda(config, steps_per_epoch=1, total_steps=100)
        assert factor(0) == pytest.approx(0.1 * 1.0) and factor(100) == pytest.approx(0.1)

    def test_cosine_warm_restarts_return_to_the_full_lr_every_cycle(self):
        config = make_config(
            overrides={
                "dataset": "synthetic",
                "schedule": "cosine",
                "steps": 100,
                "cycle_steps": 40,
                "min_lr": 1e-4,
                "lr": 1e-3,
                "crop": (64, 128),
                "max_disp": 32,
            }
        )
        factor = make_lr_lambda(config, steps_per_epoch=1, total_steps=100)
        # floor 0.1; half-way through a cycle the cosine is at (1 + 0.1) / 2.
        assert [factor(s) for s in (0, 20, 40, 60, 80)] == pytest.approx([1.0, 0.55, 1.0, 0.55, 1.0])
        assert factor(39) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 39 / 40)))
        with pytest.raises(ValueError, match="--cycle-steps must be >= 0"):
            make_config(overrides={"dataset": "synthetic", "steps": 1, "cycle_steps": -1})


class _SignalOnRead(torch.utils.data.Dataset):
    """Sends SIGTERM to this process when item ``at`` is read (as `kill PID` would)."""

    def __init__(self, dataset, at: int) -> None:
        self.dataset, self.at, self.reads = dataset, at, 0

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int):
        self.reads += 1
        if self.reads == self.at:
            os.kill(os.getpid(), signal.SIGTERM)
        return self.dataset[index]


def test_sigterm_saves_a_checkpoint_and_the_run_resumes(data, tmp_path):
    from ltnet.train.data import build_train_dataset
    from ltnet.train.trainer import Trainer

    config = make_config(
        overrides={
            "dataset": "list",
            "list_file": str(data / "train.txt"),
            "data_root": str(data),
            "steps": 2,
            "batch_size": 1,
            "crop": (HEIGHT, WIDTH),
            "max_disp": MAX_DISP,
            "out": str(tmp_path),
            "progress": False,
            "jitter": False,
        }
    )
    summary = Trainer(config, train_dataset=_SignalOnRead(build_train_dataset(config), at=1)).fit()
    assert not summary["completed"] and summary["step"] == 1
    assert torch.load(tmp_path / "last.pt", weights_only=True)["step"] == 1
    summary = Trainer(config.replace(resume="auto")).fit()
    assert summary["completed"] and summary["step"] == 2 and summary["resumed_from"].endswith("last.pt")


def test_a_signal_asks_the_loop_to_stop_and_a_second_one_interrupts():
    stop = _StopRequest()
    with stop.installed():
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.requested
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
    assert signal.getsignal(signal.SIGTERM) is not stop._handle


class TestWeightAverage:
    def test_average_of_hand_computed_updates(self):
        from ltnet.train.averaging import WeightAverage

        model = torch.nn.Linear(1, 1, bias=False)
        with torch.no_grad():
            model.weight.fill_(0.0)
        average = WeightAverage(model, decay=0.5)
        with torch.no_grad():
            model.weight.fill_(1.0)
        for _ in range(3):
            average.update(model)
        # 0 -> 0.5 -> 0.75 -> 0.875: 1 - 0.5 ** 3
        assert average.model.weight.item() == pytest.approx(0.875) and average.updates == 3
        assert model.weight.item() == 1.0
        with pytest.raises(ValueError, match="decay must be in"):
            WeightAverage(model, decay=1.0)

    def test_run_validates_ships_and_resumes_the_average(self, data, tmp_path):
        options = [
            *tiny(data),
            "--steps",
            "4",
            "--log-every",
            "1",
            "--ema-decay",
            "0.5",
            "--snapshot-every",
            "2",
            "--checkpoint-every",
            "2",
        ]
        assert run_cli(["train", *options, "--out", tmp_path / "a"]) == 0
        run = tmp_path / "a"
        last = torch.load(run / "last.pt", map_location="cpu", weights_only=True)
        assert last["average"]["updates"] == 4
        # final.pt and the snapshot beside step 4 hold the average, not the trained weights.
        assert_same_weights(weights(run / "final.pt"), last["average"]["state_dict"])
        assert_same_weights(weights(run / "ema_step_00000004.pt"), last["average"]["state_dict"])
        assert not all(torch.equal(v, last["state_dict"][k]) for k, v in last["average"]["state_dict"].items())
        # Resuming from step 2 rebuilds the same average.
        (tmp_path / "b").mkdir()
        (tmp_path / "b" / "step_00000002.pt").write_bytes((run / "step_00000002.pt").read_bytes())
        assert run_cli(["train", *options, "--out", tmp_path / "b", "--resume"]) == 0
        assert_same_weights(weights(tmp_path / "b" / "final.pt"), weights(run / "final.pt"))

    def test_soup_is_the_mean_of_parameters_and_statistics(self):
        from ltnet.train.averaging import average_weights

        def net(scale: float) -> torch.nn.Module:
            model = torch.nn.Sequential(torch.nn.Conv2d(1, 2, 1), torch.nn.BatchNorm2d(2))
            with torch.no_grad():
                model[0].weight.fill_(scale)
                model[0].bias.fill_(-scale)
                model[1].running_mean.fill_(2 * scale)
                model[1].num_batches_tracked.fill_(int(10 * scale))
            return model

        a, b, c = net(1.0), net(2.0), net(6.0)
        soup = average_weights([a, b, c])
        # (1 + 2 + 6) / 3 = 3 for every float tensor; the counter is the first model's.
        assert torch.equal(soup[0].weight, torch.full((2, 1, 1, 1), 3.0))
        assert torch.equal(soup[0].bias, torch.full((2,), -3.0))
        assert torch.equal(soup[1].running_mean, torch.full((2,), 6.0))
        assert soup[1].num_batches_tracked.item() == 10
        assert a[0].weight.flatten()[0].item() == 1.0  # the ingredients are not changed
        with pytest.raises(ValueError, match="at least 2 models"):
            average_weights([a])
        with pytest.raises(ValueError, match=r"is \(3, 1, 1, 1\) in model 1"):
            average_weights([a, torch.nn.Sequential(torch.nn.Conv2d(1, 3, 1), torch.nn.BatchNorm2d(3))])
        with pytest.raises(ValueError, match="other state-dict keys"):
            average_weights([a, torch.nn.Sequential(torch.nn.Conv2d(1, 2, 1))])

    def test_bad_decay_is_named(self):
        with pytest.raises(ValueError, match="--ema-decay must be in"):
            make_config(overrides={"dataset": "synthetic", "steps": 1, "ema_decay": 1.5})


class TestLossBeta:
    def test_reaches_the_objective_and_defaults_to_the_papers(self):
        from ltnet.train.objectives import SupervisedObjective

        base = {"dataset": "synthetic", "steps": 1}
        assert SupervisedObjective.from_config(make_config(overrides=base)).loss.beta == 1.0
        assert SupervisedObjective.from_config(make_config(overrides={**base, "loss_beta": 0.2})).loss.beta == 0.2
        for bad in (0.0, -1.0, float("nan")):
            with pytest.raises(ValueError, match="--loss-beta must be > 0"):
                make_config(overrides={**base, "loss_beta": bad})

    def test_cli_option_is_recorded_in_the_run_config(self, data, tmp_path):
        options = [*tiny(data), "--steps", "1", "--loss-beta", "0.1", "--out", tmp_path / "run"]
        assert run_cli(["train", *options]) == 0
        assert json.loads((tmp_path / "run" / "config.json").read_text())["config"]["loss_beta"] == 0.1


class TestFastPath:
    def test_channels_last_learns_the_numbers_of_the_plain_path(self, data, tmp_path):
        """The default fast path (channels-last convolutions) and the plain path (--no-channels-last),
        fp32, from the same trained weights over the same batches: the same losses and weights up
        to float rounding. (From a random initialisation the train-mode BatchNorms over 2 x 4
        pixels at 1/32 amplify rounding into 1e-4 relative loss differences at the first step.)"""
        from ltnet.model.loading import _default_weights

        if not _default_weights().is_file():
            pytest.skip("no shipped default weights to start from")
        runs = {}
        for name, extra in (("fast", []), ("plain", ["--no-channels-last"])):
            out = tmp_path / name
            code = run_cli(
                [
                    "train",
                    *tiny(data),
                    "--steps",
                    "3",
                    "--out",
                    out,
                    "--log-every",
                    "1",
                    "--lr",
                    "1e-5",
                    "--init-weights",
                    str(_default_weights()),
                    *extra,
                ]
            )
            assert code == 0
            runs[name] = (log_rows(out / "log.csv"), weights(out / "final.pt"))
        (fast_log, fast_weights), (plain_log, plain_weights) = runs["fast"], runs["plain"]
        # Measured: the logged losses equal to all 6 printed digits at every step.
        for a, b in zip(fast_log, plain_log, strict=True):
            assert float(a["loss"]) == pytest.approx(float(b["loss"]), rel=1e-4)
        # An Adam step moves a weight by about lr whatever its gradient's size, so a rounding-level
        # gradient difference can at worst move a weight 2 lr per step the other way; measured: a
        # largest difference of 4.5e-5 after 3 steps at lr 1e-5 (bound 6e-5). BatchNorm buffers
        # follow the batch statistics: measured 3e-5.
        lr, steps = 1e-5, 3
        parameters = {name for name, _ in LTNet(max_disp=MAX_DISP).named_parameters()}
        assert fast_weights.keys() == plain_weights.keys()
        for key, value in fast_weights.items():
            if not value.is_floating_point():
                assert torch.equal(value, plain_weights[key]), key
            elif key in parameters:
                assert (value - plain_weights[key]).abs().max().item() <= 2 * steps * lr, key
            else:
                torch.testing.assert_close(value, plain_weights[key], rtol=1e-4, atol=1e-4, msg=key)


def test_fast_model_options_build_the_network_they_name_and_its_checkpoint_says_so(data, tmp_path):
    """`--model fast --fast-features plain --fast-context 1 --fast-hourglass ... --fast-refine 8`: the run
    trains that network, records the options, and its weights load back as it (features, context,
    hourglass and refinement from the checkpoint)."""
    out = tmp_path / "fast"
    options = [*tiny(data), "--steps", "2", "--model", "fast", "--fast-features", "plain", "--fast-context", "1"]
    options += ["--fast-hourglass", "16", "24", "32", "--fast-refine", "8"]
    assert run_cli(["train", *options, "--out", out]) == 0
    recorded = json.loads((out / "config.json").read_text())["config"]
    assert (recorded["model"], recorded["fast_features"], recorded["fast_context"]) == ("fast", "plain", 1)
    model = load_saved(out / "last.pt")
    assert (model.model_name, model.features, model.context) == ("fast", "plain", 1)
    assert recorded["fast_hourglass"] == [16, 24, 32] and model.hourglass_channels == (16, 24, 32)
    assert len(model.hourglass.context_down) == 1
    assert recorded["fast_refine"] == 8 and model.refine_channels == 8 and model.refine is not None
    with pytest.raises(ValueError, match="--fast-refine must be 0"):
        make_config(overrides={"dataset": "synthetic", "steps": 1, "fast_refine": -2})
    with pytest.raises(ValueError, match="--fast-context must be 0, 1 or 2"):
        make_config(overrides={"dataset": "synthetic", "steps": 1, "fast_context": 3})
