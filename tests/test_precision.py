"""precision="auto": bf16 exactly where the CPU multiplies bfloat16 in hardware, fp32 elsewhere."""

from __future__ import annotations

import pytest
import torch

import ltnet.precision
from ltnet.cli import main
from ltnet.inference import StereoMatcher
from ltnet.precision import autocast_precision, bf16_hardware, resolve_precision


def _cpuinfo_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as file:
            return next((set(line.split(":", 1)[1].split()) for line in file if line.startswith("flags")), set())
    except OSError:
        return set()


@pytest.mark.parametrize("precision", ["fp32", pytest.param("bf16", marks=pytest.mark.bf16_inference)])
def test_an_explicit_precision_is_kept(precision):
    assert resolve_precision(precision) == (precision, "asked for")


def test_bf16_is_refused_with_a_reason_where_onednn_cannot_run_it(monkeypatch):
    monkeypatch.setattr(ltnet.precision, "bf16_inference_supported", lambda: False)
    for call in (lambda: resolve_precision("bf16"), lambda: StereoMatcher(max_disp=32, precision="bf16")):
        with pytest.raises(ValueError, match="precision 'bf16' needs a CPU on which oneDNN runs bf16 convolutions"):
            call()
    assert StereoMatcher(max_disp=32, precision="auto").precision in ("fp32", "bf16")


def test_onednn_bf16_support_agrees_with_the_cpu_flags():
    # oneDNN's own rule, read independently from the kernel's flags list.
    flags = _cpuinfo_flags()
    if not flags:
        pytest.skip("no /proc/cpuinfo here")
    expected = {"avx512bw", "avx512vl", "avx512dq"} <= flags or "avx_ne_convert" in flags
    assert ltnet.precision.bf16_inference_supported() == expected


@pytest.mark.parametrize("feature, expected", [("amx_bf16", "bf16"), ("avx512_bf16", "bf16"), (None, "fp32")])
def test_auto_is_bf16_only_with_bf16_hardware(monkeypatch, feature, expected):
    monkeypatch.setattr(ltnet.precision, "bf16_hardware", lambda: feature)
    precision, reason = resolve_precision("auto")
    assert precision == expected
    assert (feature or "no AMX or AVX512-BF16") in reason


def test_auto_never_picks_bf16_on_a_cpu_that_lacks_it():
    # Independent of torch's probes: the kernel's own list of CPU flags.
    flags = _cpuinfo_flags()
    if not flags:
        pytest.skip("no /proc/cpuinfo here")
    native = bool({"amx_bf16", "avx512_bf16"} & flags)
    assert resolve_precision("auto")[0] == ("bf16" if native else "fp32")


def test_without_torch_probes_the_flags_decide(monkeypatch):
    for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        monkeypatch.delattr(torch.cpu, probe, raising=False)
    monkeypatch.setattr(ltnet.precision, "_cpu_flags", lambda: {"avx2", "avx512f"})
    assert bf16_hardware() is None
    monkeypatch.setattr(ltnet.precision, "_cpu_flags", lambda: {"avx512f", "avx512_bf16"})
    assert bf16_hardware() == "avx512_bf16"


def test_the_matcher_runs_what_auto_resolves_to():
    matcher = StereoMatcher(max_disp=32)
    assert (matcher.precision, matcher.precision_reason) == resolve_precision("auto")
    assert StereoMatcher(max_disp=32, precision="fp32").precision == "fp32"


def test_an_unknown_precision_is_refused_naming_the_choices():
    with pytest.raises(ValueError, match=r"precision must be one of \('auto', 'fp32', 'bf16'\), got 'int4'"):
        StereoMatcher(max_disp=32, precision="int4")


def test_ltnet_info_says_what_auto_picks(capsys):
    assert main(["info"]) == 0
    line = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("precision auto"))
    precision, reason = resolve_precision("auto")
    assert precision in line and reason in line


# Training and adaptation: autocast_precision resolves "auto" for the device a step runs on.


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_an_explicit_autocast_precision_is_kept(precision):
    assert autocast_precision(precision, "cpu") == precision


@pytest.mark.parametrize("feature, expected", [("amx_bf16", "bf16"), (None, "fp32")])
def test_auto_autocast_on_the_cpu_follows_its_bf16_hardware(monkeypatch, feature, expected):
    monkeypatch.setattr(ltnet.precision, "bf16_hardware", lambda: feature)
    assert autocast_precision("auto", torch.device("cpu")) == expected


def test_an_unknown_autocast_precision_is_refused():
    with pytest.raises(ValueError, match=r"precision must be one of \('auto', 'fp32', 'bf16'\), got 'fp16'"):
        autocast_precision("fp16", "cpu")


class _AutocastSeen(Exception):
    pass


class _AutocastProbe(torch.nn.Module):
    """A stand-in network that reports whether its forward ran under CPU autocast."""

    def __init__(self) -> None:
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1))

    def forward(self, left, right):
        raise _AutocastSeen(torch.is_autocast_enabled("cpu"))


@pytest.mark.parametrize("feature, autocast", [("amx_bf16", True), (None, False)])
def test_training_with_auto_autocasts_only_on_bf16_hardware(monkeypatch, feature, autocast):
    from ltnet.train.objectives import SupervisedObjective

    monkeypatch.setattr(ltnet.precision, "bf16_hardware", lambda: feature)
    batch = {"left": torch.zeros(1, 3, 8, 8), "right": torch.zeros(1, 3, 8, 8)}
    with pytest.raises(_AutocastSeen) as seen:
        SupervisedObjective(32, precision="auto")(_AutocastProbe(), batch)
    assert seen.value.args == (autocast,)


def test_train_and_adapt_configs_accept_auto():
    from ltnet.train.config import AdaptConfig, TrainConfig

    TrainConfig(dataset="synthetic", steps=1, precision="auto").validate()
    assert AdaptConfig().precision == "auto"  # bf16 only where it is not emulated
    with pytest.raises(ValueError, match="--precision must be one of"):
        TrainConfig(dataset="synthetic", steps=1, precision="fp16").validate()
