"""Where ``make install`` takes torch from: prints the extra pip arguments that get the CPU wheel.

``python build_support/torch_source.py 2.13.0`` prints, for ``pip install torch==2.13.0 $(...)``:

1. nothing, when torch==VERSION is installed already or pip finds it in the configured sources
   without the network (a ``find-links`` folder, as on CI and machines with a local wheel cache);
2. else, when PyTorch's CPU index answers within PROBE_TIMEOUT_S seconds,
   ``--index-url <CPU_INDEX> --extra-index-url <PYPI>`` (PyPI alone would give the CUDA build,
   several GB);
3. else nothing: pip's own sources decide (and report), with no further wait.

Run it with the venv's python: pip picks wheels for the interpreter that runs it.
"""

from __future__ import annotations

import subprocess
import sys
import urllib.error
import urllib.request

CPU_INDEX = "https://download.pytorch.org/whl/cpu"
PYPI = "https://pypi.org/simple"
# Seconds the CPU index may take to answer before the install goes on without it.
PROBE_TIMEOUT_S = 3.0


def available_offline(version: str, pip_args: tuple[str, ...] = ()) -> bool:
    """Whether ``pip install torch==version`` resolves with no index: installed already, or a
    wheel for this interpreter in a configured ``find-links`` folder (``pip_args`` adds options,
    e.g. ``("--find-links", folder)``). Resolves only (``--dry-run``): nothing is installed."""
    command = [sys.executable, "-m", "pip", "install", "--dry-run", "--quiet", "--no-deps", "--no-index"]
    command += [*pip_args, f"torch=={version}"]
    return subprocess.run(command, capture_output=True, check=False).returncode == 0


def reachable(url: str, timeout: float = PROBE_TIMEOUT_S) -> bool:
    """Whether ``url`` answers (any HTTP status) within ``timeout`` seconds."""
    try:
        with urllib.request.urlopen(url, timeout=timeout):
            return True
    except urllib.error.HTTPError:
        return True  # it answered
    except (OSError, ValueError):
        return False


def pip_arguments(version: str, pip_args: tuple[str, ...] = (), index: str = CPU_INDEX) -> list[str]:
    """The arguments to add to ``pip install torch==version`` (see the module's docstring)."""
    if available_offline(version, pip_args):
        return []
    if reachable(index.rstrip("/") + "/"):
        return ["--index-url", index, "--extra-index-url", PYPI]
    return []


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python build_support/torch_source.py TORCH_VERSION")
    print(" ".join(pip_arguments(sys.argv[1])))
