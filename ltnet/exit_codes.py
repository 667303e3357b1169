"""Exit codes of the ``ltnet`` command line, shared by every command (a leaf module: no imports)."""

__all__ = ["EXIT_OK", "EXIT_SOME_FAILED", "EXIT_USAGE", "EXIT_INTERRUPTED"]

EXIT_OK = 0
# The run went to the end but some of its items failed (ltnet predict: pairs that could not be
# read, predicted or written; each was reported and the others written).
EXIT_SOME_FAILED = 1
# A user error (missing file, bad value), as argparse uses for usage errors.
EXIT_USAGE = 2
# Stopped by Ctrl-C / SIGINT (128 + signal 2, the shell's convention).
EXIT_INTERRUPTED = 130
