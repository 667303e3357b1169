"""The torch requirement: one minimum (build_support/torch_requirement.py) for the wheel's metadata,
the build's TORCH_TARGET_VERSION, the isolated build's requirement and the import-time check."""

from __future__ import annotations

import importlib.metadata
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "build_support"))
import torch_requirement  # noqa: E402
import torch_source  # noqa: E402

MINIMUM = torch_requirement.MINIMUM_TORCH


def test_the_wheel_requires_the_minimum_torch_not_one_release():
    deps = torch_requirement.dynamic_metadata({"requires": ["numpy"]}, {})["dependencies"]
    assert deps == [f"torch>={MINIMUM}", "numpy"]


def test_the_installed_distribution_requires_the_minimum_torch():
    requires = importlib.metadata.requires("ltnet") or []
    assert f"torch>={MINIMUM}" in requires, requires
    assert not [r for r in requires if r.startswith("torch==")], requires


def test_the_isolated_build_takes_a_torch_of_at_least_the_minimum():
    tomllib = pytest.importorskip("tomllib")
    build_requires = tomllib.loads((ROOT / "pyproject.toml").read_text())["build-system"]["requires"]
    assert f"torch>={MINIMUM}" in build_requires, build_requires


def test_the_build_targets_the_minimum_and_records_it():
    from ltnet import _build_info

    assert _build_info.TORCH_MINIMUM == MINIMUM


@pytest.mark.parametrize(
    "minimum, expected", [("2.10", "0x020a000000000000"), ("2.9", "0x0209000000000000"), ("3.0", "0x0300000000000000")]
)
def test_target_version_is_torch_s_encoding(minimum, expected):
    # torch/csrc/stable/version.h: major in the top byte, minor in the next
    assert torch_requirement.target_version_hex(minimum) == expected


@pytest.mark.parametrize(
    "version, ok",
    [("2.10.0", True), ("2.10.0+cpu", True), ("2.14.1+cu128", True), ("2.15.0a0+git123", True), ("3.0.0", True)]
    + [("2.9.1", False), ("2.1.0", False), ("1.13.1", False)],
)
def test_satisfies_compares_major_and_minor(version, ok):
    assert torch_requirement.satisfies(version, "2.10") is ok


# ---------------------------------------------------------------- make install: where torch comes from

# A torch release no machine has, so only the fake wheel of the test can provide it.
FAKE_TORCH = "9.9.0"


def _fake_torch_wheel(folder: Path, version: str = FAKE_TORCH) -> Path:
    """A minimal valid wheel named torch-VERSION (metadata only), for pip to resolve from a find-links folder."""
    import zipfile

    path = folder / f"torch-{version}-py3-none-any.whl"
    info = f"torch-{version}.dist-info"
    files = {
        f"{info}/METADATA": f"Metadata-Version: 2.1\nName: torch\nVersion: {version}\n",
        f"{info}/WHEEL": "Wheel-Version: 1.0\nGenerator: test\nRoot-Is-Purelib: true\nTag: py3-none-any\n",
    }
    files[f"{info}/RECORD"] = "".join(f"{name},,\n" for name in files) + f"{info}/RECORD,,\n"
    with zipfile.ZipFile(path, "w") as wheel:
        for name, text in files.items():
            wheel.writestr(name, text)
    return path


@pytest.fixture
def bare_pip(monkeypatch):
    """pip without this machine's configuration (its find-links, indexes and constraints)."""
    import os

    monkeypatch.setenv("PIP_CONFIG_FILE", os.devnull)
    for name in ("PIP_FIND_LINKS", "PIP_INDEX_URL", "PIP_EXTRA_INDEX_URL", "PIP_CONSTRAINT", "PIP_NO_INDEX"):
        monkeypatch.delenv(name, raising=False)


@pytest.fixture
def http_server():
    """A local HTTP server answering every GET with 200: a stand-in for a reachable index; yields its URL."""
    import http.server
    import threading

    class Ok(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200)
            self.end_headers()

        def log_message(self, *args):
            pass

    server = http.server.HTTPServer(("127.0.0.1", 0), Ok)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_port}/whl/cpu"
    server.shutdown()
    server.server_close()


def _closed_port_url() -> str:
    import socket

    with socket.socket() as probe:  # a port that was free a moment ago: nothing listens there
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    return f"http://127.0.0.1:{port}/whl/cpu"


class TestTorchSource:
    def test_a_wheel_in_a_find_links_folder_is_found_without_the_network(self, tmp_path, bare_pip):
        _fake_torch_wheel(tmp_path)
        assert torch_source.available_offline(FAKE_TORCH, ("--find-links", str(tmp_path)))
        assert not torch_source.available_offline("9.9.1", ("--find-links", str(tmp_path)))

    def test_a_local_wheel_needs_no_index_arguments(self, tmp_path, bare_pip, http_server):
        _fake_torch_wheel(tmp_path)
        assert torch_source.pip_arguments(FAKE_TORCH, ("--find-links", str(tmp_path)), index=http_server) == []

    def test_without_a_local_wheel_the_reachable_cpu_index_is_used(self, tmp_path, bare_pip, http_server):
        arguments = torch_source.pip_arguments(FAKE_TORCH, ("--find-links", str(tmp_path)), index=http_server)
        assert arguments == ["--index-url", http_server, "--extra-index-url", torch_source.PYPI]

    def test_an_unreachable_index_adds_nothing_and_does_not_wait(self, tmp_path, bare_pip):
        import time

        start = time.perf_counter()
        assert torch_source.pip_arguments(FAKE_TORCH, ("--find-links", str(tmp_path)), index=_closed_port_url()) == []
        assert time.perf_counter() - start < 30  # the pip resolve; a refused connection answers at once

    def test_reachable_needs_an_answer_within_the_timeout(self, http_server):
        assert torch_source.reachable(http_server + "/")
        assert not torch_source.reachable(_closed_port_url(), timeout=1.0)

    def test_the_makefile_installs_torch_with_its_arguments(self):
        makefile = (ROOT / "Makefile").read_text()
        assert "torch==$(TORCH_VERSION) $$($(BIN)/python build_support/torch_source.py $(TORCH_VERSION))" in makefile
