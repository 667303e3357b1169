"""precision="auto": bf16 exactly where the CPU multiplies bfloat16 in hardware, fp32 elsewhere."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest
import torch

import ltnet.precision
from ltnet.cli import main
from ltnet.inference import StereoMatcher
from ltnet.precision import (
    autocast_precision,
    bf16_hardware,
    bf16_inference_supported,
    onednn_isa_cap,
    parse_cpuinfo,
    resolve_precision,
)


def _cpuinfo_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as file:
            return next((set(line.split(":", 1)[1].split()) for line in file if line.startswith("flags")), set())
    except OSError:
        return set()


# The oneDNN caps (ONEDNN_MAX_CPU_ISA) below AVX512_CORE_BF16 and below AVX512_CORE, written out
# here independently of ltnet.precision (oneDNN's dispatcher-control documentation).
_BELOW_AVX512_BF16 = {"SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX2_VNNI_2", "AVX512_CORE", "AVX512_CORE_VNNI"}
_BELOW_AVX512_CORE = {"SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX2_VNNI_2"}
_BELOW_AMX = _BELOW_AVX512_BF16 | {"AVX512_CORE_BF16", "AVX10_1_512", "AVX512_CORE_FP16", "AVX10_2_512"}


def _cap_in_env() -> str:
    for name in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):
        if os.environ.get(name):
            return os.environ[name].upper()
    return "DEFAULT"


@pytest.fixture
def no_cap(monkeypatch):
    """No oneDNN cap in this test's environment (make test-isa sets one for the whole run)."""
    for name in ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA"):
        monkeypatch.delenv(name, raising=False)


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
    avx512 = {"avx512bw", "avx512vl", "avx512dq"} <= flags
    cap = _cap_in_env()
    if cap in _BELOW_AVX512_CORE:  # make test-isa: the cap decides, not the flags
        expected = cap == "AVX2_VNNI_2" and "avx_ne_convert" in flags
    else:
        expected = avx512 or "avx_ne_convert" in flags
    assert ltnet.precision.bf16_inference_supported() == expected


@pytest.mark.parametrize("feature, expected", [("amx_bf16", "bf16"), ("avx512_bf16", "bf16"), (None, "fp32")])
def test_auto_is_bf16_only_with_bf16_hardware(monkeypatch, feature, expected, no_cap):
    monkeypatch.setattr(ltnet.precision, "bf16_hardware", lambda: feature)
    precision, reason = resolve_precision("auto")
    assert precision == expected
    assert (feature or "no AMX or AVX512-BF16") in reason


def test_auto_never_picks_bf16_on_a_cpu_that_lacks_it():
    # Independent of torch's probes: the kernel's own list of CPU flags.
    flags = _cpuinfo_flags()
    if not flags:
        pytest.skip("no /proc/cpuinfo here")
    cap = _cap_in_env()
    if cap in _BELOW_AVX512_BF16:
        usable = set()
    else:
        usable = {"avx512_bf16"} if cap in _BELOW_AMX else {"amx_bf16", "avx512_bf16"}
    native = bool(usable & flags)
    assert resolve_precision("auto")[0] == ("bf16" if native else "fp32")


def test_without_torch_probes_the_flags_decide(monkeypatch, no_cap):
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


# The CPU flag reader: /proc/cpuinfo of x86 ("flags") and of ARM ("Features", no x86 names).

_X86_CPUINFO = """\
processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC 9R14 96-Core Processor
flags\t\t: fpu sse4_1 avx2 fma avx512f avx512bw avx512vl avx512dq avx512_vnni avx512_bf16

processor\t: 1
model name\t: AMD EPYC 9R14 96-Core Processor
flags\t\t: fpu sse4_1 avx2 fma avx512f avx512bw avx512vl avx512dq avx512_vnni avx512_bf16
"""

# An AWS Graviton3 (Neoverse-V1): no model name, the core by number; bf16 is ARM's own feature.
_ARM_CPUINFO = """\
processor\t: 0
BogoMIPS\t: 2100.00
Features\t: fp asimd evtstrm aes pmull sha1 sha2 crc32 atomics fphp asimdhp cpuid asimdrdm jscvt fcma \
lrcpc dcpop sha3 sm3 sm4 asimddp sha512 sve asimdfhm dit uscat ilrcpc flagm ssbs paca pacg dcpodp svei8mm \
svebf16 i8mm bf16 dgh rng
CPU implementer\t: 0x41
CPU architecture: 8
CPU variant\t: 0x1
CPU part\t: 0xd40
CPU revision\t: 1
"""


def test_the_cpuinfo_reader_reads_x86():
    model, flags = parse_cpuinfo(_X86_CPUINFO)
    assert model == "AMD EPYC 9R14 96-Core Processor"
    assert {"avx2", "avx512_bf16", "avx512bw"} <= flags and "amx_bf16" not in flags


def test_the_cpuinfo_reader_reads_arm():
    model, flags = parse_cpuinfo(_ARM_CPUINFO)
    assert "Neoverse-V1" in model
    assert {"asimd", "sve", "bf16", "i8mm"} <= flags
    assert not flags & {"avx2", "avx512f", "avx512_bf16", "amx_bf16"}
    # An unknown core is named by its numbers, and no text gives nothing.
    assert parse_cpuinfo(_ARM_CPUINFO.replace("0xd40", "0xfff"))[0] == "ARM implementer 0x41 part 0xfff"
    assert parse_cpuinfo("") == ("", set())


def test_on_an_arm_cpu_auto_is_fp32_and_bf16_follows_torchs_probe(monkeypatch, no_cap):
    # ARM's bf16 (BFMMLA) is neither AMX nor AVX512-BF16: auto stays fp32 (not measured there).
    for probe in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        monkeypatch.delattr(torch.cpu, probe, raising=False)
    monkeypatch.setattr(ltnet.precision, "_cpu_flags", lambda: parse_cpuinfo(_ARM_CPUINFO)[1])
    assert bf16_hardware() is None
    assert resolve_precision("auto")[0] == "fp32"
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)  # oneDNN (ACL) runs bf16
    assert bf16_inference_supported()


# oneDNN's ISA cap (ONEDNN_MAX_CPU_ISA): the decisions follow what oneDNN will run, not the flags.


@pytest.mark.parametrize(
    "env, cap",
    [
        ({}, None),
        ({"ONEDNN_MAX_CPU_ISA": "DEFAULT"}, None),
        ({"ONEDNN_MAX_CPU_ISA": "avx2"}, "AVX2"),  # oneDNN reads it case-insensitively
        ({"ONEDNN_MAX_CPU_ISA": "AVX512_CORE_BF16"}, "AVX512_CORE_BF16"),
        ({"ONEDNN_MAX_CPU_ISA": "NOT_AN_ISA"}, None),  # oneDNN ignores an unknown value
        ({"DNNL_MAX_CPU_ISA": "SSE41"}, "SSE41"),  # the older name
        ({"ONEDNN_MAX_CPU_ISA": "AVX2", "DNNL_MAX_CPU_ISA": "SSE41"}, "AVX2"),  # the new name wins
        ({"ONEDNN_MAX_CPU_ISA": "", "DNNL_MAX_CPU_ISA": "SSE41"}, "SSE41"),  # an empty one is unset
    ],
)
def test_the_onednn_cap_is_read_as_onednn_reads_it(monkeypatch, no_cap, env, cap):
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    assert onednn_isa_cap() == cap


@pytest.fixture
def amx_cpu(monkeypatch):
    """torch's probes say: AMX, AVX512-BF16, and oneDNN runs bf16 (a Sapphire Rapids Xeon)."""
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True, raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: True, raising=False)
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True)
    monkeypatch.setattr(ltnet.precision, "_cpu_flags", lambda: {"avx512f", "avx512bw", "avx512vl", "avx512dq"})


@pytest.mark.parametrize(
    "cap, hardware, auto, bf16_runs",
    [
        (None, "amx_bf16", "bf16", True),
        ("AVX512_CORE_AMX", "amx_bf16", "bf16", True),
        ("AVX512_CORE_BF16", "avx512_bf16", "bf16", True),  # AMX capped off, AVX512-BF16 left
        ("AVX512_CORE_VNNI", None, "fp32", True),  # bf16 emulated on AVX-512: auto is fp32
        ("AVX512_CORE", None, "fp32", True),
        ("AVX2", None, "fp32", False),  # below AVX512_CORE oneDNN refuses bf16 convolutions
        ("SSE41", None, "fp32", False),
        ("AVX2_VNNI_2", None, "fp32", False),  # would need AVX-NE-CONVERT, which this CPU lacks
    ],
)
def test_the_decisions_follow_the_onednn_cap(monkeypatch, no_cap, amx_cpu, cap, hardware, auto, bf16_runs):
    if cap:
        monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", cap)
    assert bf16_hardware() == hardware
    precision, reason = resolve_precision("auto")
    assert precision == auto
    if auto == "fp32":
        assert f"ONEDNN_MAX_CPU_ISA={cap}" in reason and "no AMX or AVX512-BF16" in reason
    assert autocast_precision("auto", "cpu") == auto
    assert bf16_inference_supported() == bf16_runs
    if not bf16_runs:
        with pytest.raises(ValueError, match=f"ONEDNN_MAX_CPU_ISA={cap} keeps oneDNN below both"):
            resolve_precision("bf16")
    else:
        assert resolve_precision("bf16") == ("bf16", "asked for")


def test_the_bf16_inference_marker_follows_the_cap(monkeypatch, no_cap, amx_cpu):
    from cpu_support import bf16_inference_skip_reason

    assert bf16_inference_skip_reason() is None
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    assert "ONEDNN_MAX_CPU_ISA=AVX2" in bf16_inference_skip_reason()


def test_onednn_runs_under_the_cap_that_ltnet_reads():
    # A fresh process (oneDNN reads the variable once): oneDNN's own report of its ISA, and
    # ltnet's reading of the same variable.
    code = textwrap.dedent(
        """
        import torch
        from ltnet.precision import bf16_inference_supported, onednn_isa_cap, resolve_precision
        conv = torch.nn.Conv2d(64, 64, 3)
        with torch.no_grad():
            conv(torch.rand(4, 64, 56, 56))
        print("ltnet", onednn_isa_cap(), bf16_inference_supported(), resolve_precision("auto")[0])
        """
    )
    env = {**os.environ, "ONEDNN_MAX_CPU_ISA": "sse41", "ONEDNN_VERBOSE": "1"}
    env.pop("DNNL_MAX_CPU_ISA", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    if "isa:" not in out.stdout:
        pytest.skip("this torch's oneDNN printed no ISA line (built without verbose mode or without oneDNN)")
    assert "isa:Intel SSE4.1" in out.stdout
    assert "ltnet SSE41 False fp32" in out.stdout
