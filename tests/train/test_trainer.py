"""The Trainer's pluggable parts: a custom objective is what each step minimises (in the mode it
asks for), a custom scorer is what picks best.pt.

A one-weight network on a tiny in-memory set keeps these fast; the LTNet end-to-end runs (the
default objective and scorer) are in test_train.py.
"""

from __future__ import annotations

import copy
import csv
import math

import pytest
import torch
import torch.nn as nn
from torch.utils.data import Dataset

from ltnet.train.config import ADAM_BETAS, make_config
from ltnet.train.objectives import Objective, SupervisedObjective
from ltnet.train.scorers import Scorer
from ltnet.train.trainer import Trainer

PAIRS = 8
BATCH = 2
STEPS = PAIRS // BATCH  # one epoch
LR = 0.1


class TinyNet(nn.Module):
    """disparity = w * BN(mean colour of the left image): one weight, and BN statistics to watch."""

    def __init__(self) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.tensor(0.5))
        self.bn = nn.BatchNorm2d(1, affine=False)

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        return self.w * self.bn(left.mean(dim=1, keepdim=True))

    def save(self, path) -> None:
        torch.save({"state_dict": self.state_dict(), "metadata": {}}, path)


class Pairs(Dataset):
    """PAIRS samples with distinct images and a constant ground truth per sample."""

    def __len__(self) -> int:
        return PAIRS

    def __getitem__(self, index: int) -> dict:
        left = torch.arange(48, dtype=torch.float32).reshape(3, 4, 4) * 0.01 * (index + 1)
        return {"left": left, "right": left.flip(-1), "disp": torch.full((1, 4, 4), 2.0), "index": index}


def mse(model: nn.Module, batch: dict) -> torch.Tensor:
    return ((model(batch["left"], batch["right"]) - batch["disp"]) ** 2).mean()


class Regression(Objective):
    """Mean squared error against batch["disp"]; records each call's batch and model mode."""

    components = ("twice",)

    def __init__(self, train_mode: bool = True) -> None:
        self.train_mode = train_mode
        self.calls: list[tuple[dict, bool]] = []

    def __call__(self, model, batch):
        self.calls.append((batch, model.training))
        loss = mse(model, batch)
        return loss, {"twice": 2 * loss.detach()}


class ScriptedScorer(Scorer):
    """Returns the scores it is given, one per call; records what it was called with. Leaves the
    model in train mode, as a careless scorer might."""

    name = "heldout"
    columns = ("heldout", "call")
    scalars = ("heldout",)

    def __init__(self, scores: list[float]) -> None:
        self.scores = list(scores)
        self.calls: list[tuple[dict, object, torch.device]] = []

    def __call__(self, model, dataset, device):
        self.calls.append((copy.deepcopy(model.state_dict()), dataset, device))
        model.train()
        return {"heldout": self.scores[len(self.calls) - 1], "call": len(self.calls)}


def config(tmp_path, **changes):
    return make_config(
        overrides={
            "dataset": "synthetic",
            "steps": STEPS,
            "batch_size": BATCH,
            "crop": (64, 128),
            "max_disp": 32,
            "lr": LR,
            "log_every": 1,
            "snapshot_every": 0,
            "out": str(tmp_path),
            "progress": False,
            **changes,
        }
    )


def replay(initial: nn.Module, calls: list[tuple[dict, bool]]) -> nn.Module:
    """The weights Adam reaches when it minimises ``mse`` on the recorded batches, in order."""
    model = copy.deepcopy(initial)
    optimizer = torch.optim.Adam(model.parameters(), lr=LR, betas=ADAM_BETAS)
    for batch, training in calls:
        model.train(training)
        loss = mse(model, batch)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return model


def rows(path) -> list[dict[str, str]]:
    with open(path, newline="") as file:
        return list(csv.DictReader(file))


class TestObjective:
    def test_custom_objective_gets_every_batch_and_its_loss_is_what_adam_minimises(self, tmp_path):
        model, objective = TinyNet(), Regression()
        initial = copy.deepcopy(model)
        summary = Trainer(config(tmp_path), model=model, train_dataset=Pairs(), objective=objective).fit()
        assert summary["completed"] and len(objective.calls) == STEPS
        data = Pairs()
        seen = []
        for batch, training in objective.calls:
            assert training
            for j, index in enumerate(batch["index"].tolist()):
                assert torch.equal(batch["left"][j], data[index]["left"])
                seen.append(index)
        assert sorted(seen) == list(range(PAIRS))  # one epoch: every pair once
        expected = replay(initial, objective.calls)
        for key, value in expected.state_dict().items():
            assert torch.equal(model.state_dict()[key], value), key
        log = rows(tmp_path / "log.csv")
        assert [int(r["step"]) for r in log] == list(range(1, STEPS + 1))
        assert "twice" in log[0] and "epe" not in log[0]  # the objective's components are the columns
        for row in log:
            assert float(row["twice"]) == pytest.approx(2 * float(row["loss"]), rel=1e-5)
        assert float(log[-1]["loss"]) < float(log[0]["loss"])

    def test_eval_mode_objective_keeps_batchnorm_statistics_frozen_through_validations(self, tmp_path):
        model, objective = TinyNet(), Regression(train_mode=False)
        initial = copy.deepcopy(model)
        scorer = ScriptedScorer([1.0] * (STEPS + 1))
        Trainer(
            config(tmp_path, val_every=1),
            model=model,
            train_dataset=Pairs(),
            val_dataset=Pairs(),
            objective=objective,
            scorer=scorer,
        ).fit()
        # The scorer left the model in train mode after each validation; the trainer put it back.
        assert [training for _, training in objective.calls] == [False] * STEPS
        assert torch.equal(model.bn.running_mean, initial.bn.running_mean)
        assert torch.equal(model.bn.running_var, initial.bn.running_var)
        assert int(model.bn.num_batches_tracked) == 0
        assert not torch.equal(model.w, initial.w)  # it trained

    def test_an_objective_without_the_interface_is_named(self, tmp_path):
        with pytest.raises(TypeError, match="objective must be callable"):
            Trainer(config(tmp_path), model=TinyNet(), train_dataset=Pairs(), objective=object())
        with pytest.raises(TypeError, match="objective function has no attribute 'train_mode'"):
            Trainer(config(tmp_path), model=TinyNet(), train_dataset=Pairs(), objective=lambda model, batch: None)

    def test_supervised_objective_rejects_an_unknown_precision(self):
        with pytest.raises(ValueError, match="SupervisedObjective: precision must be one of"):
            SupervisedObjective(32, precision="fp16")


class TestScorer:
    def test_custom_scorer_value_picks_best_pt(self, tmp_path):
        # Validations after steps 1, 2, 3 and at the end (step 4); NaN never wins.
        scorer = ScriptedScorer([3.0, 1.0, 2.0, math.nan])
        val_data = Pairs()
        model = TinyNet()
        summary = Trainer(
            config(tmp_path, val_every=1),
            model=model,
            train_dataset=Pairs(),
            val_dataset=val_data,
            objective=Regression(),
            scorer=scorer,
        ).fit()
        assert summary["best"] == {"heldout": 1.0, "step": 2}
        assert summary["best_weights"] == str(tmp_path / "best.pt")
        best = torch.load(tmp_path / "best.pt", weights_only=True)["state_dict"]
        at_step_2 = scorer.calls[1][0]
        assert all(torch.equal(best[k], at_step_2[k]) for k in at_step_2)
        assert not torch.equal(best["w"], model.w.detach())
        assert all(dataset is val_data and device == torch.device("cpu") for _, dataset, device in scorer.calls)
        log = rows(tmp_path / "val.csv")
        assert list(log[0]) == ["step", "heldout", "call"]
        assert [(r["step"], r["heldout"]) for r in log] == [("1", "3"), ("2", "1"), ("3", "2"), ("4", "nan")]

    def test_patience_stops_after_that_many_validations_without_a_better_score(self, tmp_path):
        # 16 steps, validations after each: best at step 2, then 3 validations without a better
        # one (steps 3, 4, 5): the run stops at step 5 (no second validation of the same weights)
        # and keeps the step-2 weights as best.pt.
        scorer = ScriptedScorer([3.0, 1.0, 2.0, 1.5, 1.0, 0.5])
        summary = Trainer(
            config(tmp_path, val_every=1, steps=16, patience=3),
            model=TinyNet(),
            train_dataset=Pairs(),
            val_dataset=Pairs(),
            objective=Regression(),
            scorer=scorer,
        ).fit()
        assert summary["stopped_early"] and summary["completed"] and summary["step"] == 5
        assert summary["best"] == {"heldout": 1.0, "step": 2} and len(scorer.calls) == 5
        assert [r["step"] for r in rows(tmp_path / "val.csv")] == ["1", "2", "3", "4", "5"]
        assert (tmp_path / "final.pt").is_file()

    def test_patience_needs_validations(self, tmp_path):
        with pytest.raises(ValueError, match="--patience needs --val-every"):
            config(tmp_path, patience=2)

    def test_a_scorer_without_the_interface_is_named(self, tmp_path):
        class Nameless:
            columns = scalars = ("x",)

            def __call__(self, model, dataset, device):
                return {"x": 0.0}

        with pytest.raises(TypeError, match="scorer Nameless has no attribute 'name'"):
            Trainer(config(tmp_path), model=TinyNet(), train_dataset=Pairs(), objective=Regression(), scorer=Nameless())
