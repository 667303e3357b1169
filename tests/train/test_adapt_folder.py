"""Offline self-supervised adaptation on a folder of pairs (ltnet.train.adapt_folder.adapt_to_folder,
``ltnet adapt``), the test-time adaptation of StereoMatcher (adapt_steps) and ``ltnet predict --adapt``,
on a small random LTNet and tiny PNG pairs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from ltnet.cli import main
from ltnet.inference import StereoMatcher
from ltnet.model import LTNet
from ltnet.model.loading import load_saved
from ltnet.train.adapt_folder import ADAPTED_WEIGHTS, START_WEIGHTS, adapt_to_folder
from ltnet.train.objectives import SelfSupervisedObjective
from ltnet.train.scorers import PhotometricScorer

MAX_DISP = 32
HEIGHT, WIDTH = 64, 96
TRUE_DISP = 4
# fp32 on every CPU: "auto" is bf16 where the CPU has AVX512-BF16 or AMX, and a bf16 score depends
# on the kernels that run it (the weights' layout, the ISA), so a re-score need not reproduce it
# (1.1 % off on a Zen 4 EPYC) and which step wins can change. `ltnet adapt` runs "auto" below.
FAST = dict(steps=4, val_every=2, crop=(64, 96), max_disp=MAX_DISP, progress=False, threads=1, precision="fp32")


# Small cases: one thread runs them faster than two (conftest.one_thread).
pytestmark = pytest.mark.usefixtures("one_thread")


def _scene(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A smooth random scene at a constant disparity, uint8 RGB: right(x) = left(x + TRUE_DISP)."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((HEIGHT // 4, (WIDTH + TRUE_DISP) // 4 + 1, 3)).astype(np.float32)
    scene = cv2.resize(coarse, ((coarse.shape[1]) * 4, HEIGHT), interpolation=cv2.INTER_LINEAR)
    scene = (scene * 255).round().astype(np.uint8)
    return scene[:, :WIDTH].copy(), scene[:, TRUE_DISP : TRUE_DISP + WIDTH].copy()


def _write_pairs(root: Path, count: int) -> tuple[Path, Path]:
    left_dir, right_dir = root / "left", root / "right"
    left_dir.mkdir(parents=True)
    right_dir.mkdir(parents=True)
    for i in range(count):
        left, right = _scene(i)
        cv2.imwrite(str(left_dir / f"{i:03d}.png"), left[..., ::-1])
        cv2.imwrite(str(right_dir / f"{i:03d}.png"), right[..., ::-1])
    return left_dir, right_dir


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "random.pt"
    LTNet(max_disp=MAX_DISP).save(path)
    return path


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> tuple[Path, Path]:
    return _write_pairs(tmp_path_factory.mktemp("pairs"), 4)


def _state(path: Path) -> dict[str, torch.Tensor]:
    return load_saved(path).state_dict()


def _same_state(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


class TestFolderRun:
    def test_writes_the_run_and_weights_the_matcher_loads(self, tmp_path, folders, weights):
        summary = adapt_to_folder(*folders, tmp_path / "run", weights=weights, **FAST)
        run = tmp_path / "run"
        for name in (START_WEIGHTS, ADAPTED_WEIGHTS, "last.pt", "log.csv", "val.csv", "adapt_summary.json"):
            assert (run / name).is_file(), name
        assert summary["completed"] and summary["step"] == 4
        assert (summary["train_pairs"], summary["held_out_pairs"]) == (3, 1)
        assert summary["held_out_after"] <= summary["held_out_before"]
        assert json.loads((run / "adapt_summary.json").read_text())["kept_start"] == summary["kept_start"]
        # start.pt holds the weights it started from, bit for bit
        assert _same_state(_state(run / START_WEIGHTS), _state(weights))
        matcher = StereoMatcher(run / ADAPTED_WEIGHTS, max_disp=MAX_DISP)
        disparity = matcher.compute(*_scene(9))
        assert disparity.shape == (HEIGHT, WIDTH) and np.isfinite(disparity).all()

    def test_the_guard_rail_keeps_the_start_when_adaptation_makes_it_worse(self, tmp_path, folders, weights):
        # lr 1 wrecks the weights in one Adam step: no held-out score can beat the start.
        summary = adapt_to_folder(*folders, tmp_path / "run", weights=weights, lr=1.0, patience=0, **FAST)
        assert summary["kept_start"]
        assert summary["held_out_after"] == summary["held_out_before"]
        assert _same_state(_state(tmp_path / "run" / ADAPTED_WEIGHTS), _state(weights))

    def test_diverged_weights_score_worst_not_zero(self, folders, weights):
        # NaN weights keep no pixel; a mean over no pixels must not pass for a perfect score.
        model = load_saved(weights).eval()
        with torch.no_grad():
            for parameter in model.parameters():
                parameter.fill_(float("nan"))
        held = _held_out_dataset(folders, ["000", "001"])
        scored = PhotometricScorer(SelfSupervisedObjective(MAX_DISP, precision="fp32"))(model, held, "cpu")
        assert scored["photometric"] == float("inf") and scored["pairs"] == 2

    def test_adapted_weights_are_the_best_held_out_ones(self, tmp_path, folders, weights):
        summary = adapt_to_folder(*folders, tmp_path / "run", weights=weights, lr=2e-4, **FAST)  # fp32
        if summary["kept_start"]:
            pytest.skip("no step beat the start on this tiny run (checked by the guard-rail test)")
        # adapted.pt is the best step's weights: its held-out score, recomputed (other layout:
        # channels-first), is the summary's
        objective = SelfSupervisedObjective(MAX_DISP, precision="fp32")
        held = _held_out_dataset(folders, summary["held_out_names"])
        rescored = PhotometricScorer(objective)(load_saved(tmp_path / "run" / ADAPTED_WEIGHTS).eval(), held, "cpu")
        assert rescored["photometric"] == pytest.approx(summary["held_out_after"], rel=1e-3)

    def test_a_finished_run_keeps_three_weights_files(self, tmp_path, folders, weights):
        """start.pt (the guard's reference), adapted.pt (the choice) and last.pt (to resume or
        extend); the trainer's best.pt became adapted.pt and final.pt duplicated last.pt."""
        adapt_to_folder(*folders, tmp_path / "run", weights=weights, lr=2e-4, **FAST)
        assert sorted(p.name for p in (tmp_path / "run").glob("*.pt")) == ["adapted.pt", "last.pt", "start.pt"]
        summary = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert summary["best_weights"] == str(tmp_path / "run" / ADAPTED_WEIGHTS) and summary["final_weights"] is None
        # extended by two more steps: still three files, and adapted.pt loads
        adapt_to_folder(*folders, tmp_path / "run", weights=weights, lr=2e-4, **{**FAST, "steps": 6})
        assert sorted(p.name for p in (tmp_path / "run").glob("*.pt")) == ["adapted.pt", "last.pt", "start.pt"]
        load_saved(tmp_path / "run" / ADAPTED_WEIGHTS)

    def test_a_second_call_resumes_the_run(self, tmp_path, folders, weights):
        options = {**FAST, "steps": 2}
        adapt_to_folder(*folders, tmp_path / "run", weights=weights, **options)
        summary = adapt_to_folder(*folders, tmp_path / "run", weights=weights, **{**FAST, "steps": 4})
        assert summary["resumed_from"] is not None and summary["step"] == 4
        rows = (tmp_path / "run" / "log.csv").read_text().splitlines()
        assert [int(r.split(",")[0]) for r in rows[1:]] == sorted({int(r.split(",")[0]) for r in rows[1:]})

    def test_resuming_with_other_weights_is_refused(self, tmp_path, folders, weights):
        adapt_to_folder(*folders, tmp_path / "run", weights=weights, **{**FAST, "steps": 2})
        other = tmp_path / "other.pt"
        torch.manual_seed(1)
        LTNet(max_disp=MAX_DISP).save(other)
        with pytest.raises(ValueError, match="holds an adaptation of other inputs.*weights"):
            adapt_to_folder(*folders, tmp_path / "run", weights=other, **FAST)
        # resume=False starts it over from the new weights
        adapt_to_folder(*folders, tmp_path / "run", weights=other, resume=False, **{**FAST, "steps": 2})
        assert _same_state(_state(tmp_path / "run" / START_WEIGHTS), _state(other))


def _held_out_dataset(folders, names):
    from ltnet.data.datasets import StereoDataset, StereoPair

    left_dir, right_dir = folders
    return StereoDataset(
        [StereoPair(left=str(left_dir / f"{n}.png"), right=str(right_dir / f"{n}.png"), name=n) for n in names]
    )


class TestFolderRunInput:
    def test_one_pair_is_too_few(self, tmp_path, weights):
        folders = _write_pairs(tmp_path, 1)
        with pytest.raises(ValueError, match="at least 2 pairs"):
            adapt_to_folder(*folders, tmp_path / "run", weights=weights, **FAST)

    def test_an_empty_folder(self, tmp_path, weights):
        (tmp_path / "l").mkdir()
        (tmp_path / "r").mkdir()
        with pytest.raises(ValueError, match="no"):
            adapt_to_folder(tmp_path / "l", tmp_path / "r", tmp_path / "run", weights=weights, **FAST)

    @pytest.mark.parametrize(
        "option, value, named",
        [
            ("held_out", 1.0, "--held-out"),
            ("steps", 0, "--steps"),
            ("lr", -1.0, "--lr"),
            ("max_disp", 0, "--max-disp"),
            ("crop", (64, 100), "--crop"),
            ("precision", "fp16", "--precision"),
        ],
    )
    def test_options_out_of_range_name_themselves(self, tmp_path, folders, weights, option, value, named):
        with pytest.raises(ValueError, match=named):
            adapt_to_folder(*folders, tmp_path / "run", weights=weights, **{**FAST, option: value})
        assert not (tmp_path / "run").exists()  # refused before anything was written

    def test_any_range_runs_at_the_next_multiple_as_predict_does(self, tmp_path, folders, weights):
        """One rule for predict and adapt: --max-disp takes any N >= 1; the network adapts at
        the next multiple of 32 (the record keeps the N asked for)."""
        adapt_to_folder(*folders, tmp_path / "run", weights=weights, **{**FAST, "max_disp": MAX_DISP - 7})
        assert json.loads((tmp_path / "run" / "config.json").read_text())["config"]["max_disp"] == MAX_DISP
        options = json.loads((tmp_path / "run" / "adapt_options.json").read_text())
        assert options["max_disp"] == MAX_DISP - 7

    def test_images_too_small_for_the_range(self, tmp_path, folders, weights):
        with pytest.raises(ValueError, match="too small"):
            adapt_to_folder(*folders, tmp_path / "run", weights=weights, **{**FAST, "max_disp": 128})


class TestAdaptCommand:
    def test_adapt_then_predict_with_the_adapted_weights(self, tmp_path, folders, weights, capsys):
        run = tmp_path / "run"
        argv = ["adapt", *map(str, folders), "--out", str(run), "--weights", str(weights), "--steps", "2"]
        argv += ["--val-every", "2", "--crop", "64", "96", "--max-disp", str(MAX_DISP), "--threads", "1"]
        assert main(argv) == 0
        printed = capsys.readouterr().out
        assert "held-out photometric error" in printed and str(run / ADAPTED_WEIGHTS) in printed
        out = tmp_path / "pred"
        argv = ["predict", *map(str, folders), "-o", str(out), "--weights", str(run / ADAPTED_WEIGHTS)]
        assert main([*argv, "--max-disp", str(MAX_DISP)]) == 0
        assert len(list(out.glob("*.png"))) == 4

    def test_a_missing_weights_file_is_a_usage_error(self, tmp_path, folders, capsys):
        argv = ["adapt", *map(str, folders), "--out", str(tmp_path / "run"), "--weights", str(tmp_path / "no.pt")]
        assert main(argv) == 2
        assert "--weights: no such file" in capsys.readouterr().err


class TestMatcherAdaptation:
    def test_adapted_compute_leaves_the_model_and_matches_adapt_to_pair(self, weights):
        # fp32 on every CPU ("auto" adapts in bf16 on AVX512-BF16 / AMX CPUs): this checks the
        # bookkeeping and the equivalence with adapt_to_pair; bf16 adaptation is checked below
        # on trained weights (random ones diverged in bf16 at the second step on a Zen 4 EPYC).
        matcher = StereoMatcher(weights, max_disp=MAX_DISP, adapt_steps=2, precision="fp32")
        before = {k: v.clone() for k, v in matcher.model.state_dict().items()}
        left, right = _scene(7)
        disparity = matcher.compute(left, right)
        assert disparity.shape == (HEIGHT, WIDTH) and disparity.dtype == np.float32
        assert _same_state(before, matcher.model.state_dict())
        assert len(matcher.last_adaptation.loss) == 2 and len(matcher.last_adaptation.check) == 3
        # the same steps through the library function give the same disparity
        from ltnet.adapt import adapt_to_pair

        def tensor(rgb):
            return torch.from_numpy(rgb.astype(np.float32) / 255).permute(2, 0, 1)[None]

        expected = adapt_to_pair(matcher.model, tensor(left), tensor(right), steps=2, precision=matcher.precision).disp
        np.testing.assert_allclose(disparity, expected[0, 0].float().numpy(), atol=1e-3)

    @pytest.mark.bf16_training
    def test_bf16_adaptation_of_trained_weights_stays_finite_and_near_fp32(self):
        # The shipped weights, 2 steps on a smooth random pair under bf16 autocast: every step's
        # loss finite (no divergence: 3 check entries), and the guard's measure of each step
        # within 15 % of fp32's (measured 4.6, 2.5 and 5.1 % on an AVX2 EPYC, bf16 emulated:
        # the photometric error of a well-matched pair is small, 0.02, and bf16 rounds the
        # disparity it is measured at).
        import ltnet.model.loading
        from ltnet.adapt import adapt_to_pair
        from ltnet.model import load_model

        if not ltnet.model.loading.default_weights_available():
            pytest.skip("no shipped default weights")
        model = load_model(None, max_disp=MAX_DISP)
        left, right = (torch.from_numpy(v.astype(np.float32) / 255).permute(2, 0, 1)[None] for v in _scene(7))
        records = {p: adapt_to_pair(model, left, right, steps=2, precision=p).record for p in ("fp32", "bf16")}
        bf16, fp32 = records["bf16"], records["fp32"]
        assert bf16.precision == "bf16" and bf16.diverged_at is None
        assert len(bf16.loss) == 2 and len(bf16.check) == 3 and all(np.isfinite(bf16.loss + bf16.check))
        assert bf16.check != fp32.check
        np.testing.assert_allclose(bf16.check, fp32.check, rtol=0.15)

    def test_carry_starts_the_next_pair_from_the_adapted_weights(self, weights):
        matcher = StereoMatcher(weights, max_disp=MAX_DISP, adapt_steps=2, adapt_carry=True)
        matcher.compute(*_scene(7))
        carried = matcher._adapted
        assert carried is not None and carried is not matcher.model
        matcher.reset()
        assert matcher._adapted is None

    @pytest.mark.parametrize("steps", [-1, 1.5, True])
    def test_bad_adapt_steps(self, weights, steps):
        with pytest.raises(ValueError, match="adapt_steps"):
            StereoMatcher(weights, max_disp=MAX_DISP, adapt_steps=steps)

    def test_predict_rejects_adapt_carry_without_adapt(self, tmp_path, folders, capsys):
        argv = ["predict", *map(str, folders), "-o", str(tmp_path / "o"), "--adapt-carry"]
        assert main(argv) == 2
        assert "--adapt-carry needs --adapt" in capsys.readouterr().err


class _ConstantDisparity(torch.nn.Module):
    """A stand-in network whose two views see one constant disparity everywhere."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value = value
        self.unused = torch.nn.Parameter(torch.zeros(()))

    def forward_views(self, left, right):
        b, _, h, w = left.shape
        return {
            "disp": torch.full((b, 1, h, w), self.value),
            "disp_right_low": torch.full((b, 1, h // 4, w // 4), self.value),
        }


class TestPhotometricScorer:
    def test_the_true_disparity_scores_best_and_explains_the_pair(self, tmp_path):
        folders = _write_pairs(tmp_path, 2)
        names = ["000", "001"]
        held = _held_out_dataset(folders, names)
        scorer = PhotometricScorer(SelfSupervisedObjective(MAX_DISP))
        scores = {d: scorer(_ConstantDisparity(d), held, "cpu") for d in (0.0, 2.0, float(TRUE_DISP), 6.0)}
        # right(x) = left(x + 4) exactly: at d = 4 the rebuilt left is the left (up to 8-bit rounding)
        assert scores[float(TRUE_DISP)]["photometric"] < 0.01
        assert min(scores[d]["photometric"] for d in (0.0, 2.0, 6.0)) > 5 * scores[float(TRUE_DISP)]["photometric"]
        assert scores[float(TRUE_DISP)]["pairs"] == 2
        # the pixels whose match leaves the image (x < d) are not scored
        assert scores[float(TRUE_DISP)]["kept"] <= 1 - TRUE_DISP / WIDTH + 1e-6


def test_a_pair_of_two_sizes_is_refused_naming_it(tmp_path, weights):
    left_dir, right_dir = _write_pairs(tmp_path, 3)
    cv2.imwrite(str(right_dir / "001.png"), np.zeros((HEIGHT, WIDTH - 8, 3), np.uint8))
    with pytest.raises(ValueError, match="001.png"):
        adapt_to_folder(left_dir, right_dir, tmp_path / "run", weights=weights, **FAST)


def test_one_folder_of_named_pairs(tmp_path, weights):
    left_dir, right_dir = _write_pairs(tmp_path, 3)
    rig = tmp_path / "rig"
    rig.mkdir()
    for path in left_dir.iterdir():
        path.rename(rig / f"{path.stem}_left.png")
    for path in right_dir.iterdir():
        path.rename(rig / f"{path.stem}_right.png")
    summary = adapt_to_folder(rig, None, tmp_path / "run", weights=weights, **{**FAST, "steps": 2})
    assert (summary["train_pairs"], summary["held_out_pairs"]) == (2, 1)
    assert (
        main(
            [
                "adapt",
                str(rig),
                "--out",
                str(tmp_path / "run2"),
                "--weights",
                str(weights),
                "--steps",
                "1",
                "--val-every",
                "1",
                "--crop",
                "64",
                "96",
                "--max-disp",
                str(MAX_DISP),
            ]
        )
        == 0
    )
