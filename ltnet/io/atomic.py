"""Files written whole or not at all: each is written to a temporary name in its own folder,
flushed to disk and renamed into place, so that a kill at any moment leaves either the complete
file or none under its final name.

The temporary of ``out/pair.png`` is ``out/.pair.png.<8 hex digits>.ltnet-partial.png``: hidden,
recognisable (:data:`PARTIAL_MARKER`), in the same folder (a rename across file systems is not
atomic) and ending in the final suffix (OpenCV picks the image format by it).
:func:`remove_partial_files` deletes those a killed run left behind.

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> with tempfile.TemporaryDirectory() as name:
    ...     folder = Path(name)
    ...     with atomic_write(folder / "a.txt") as temporary:
    ...         _ = temporary.write_text("complete")
    ...     print((folder / "a.txt").read_text(), sorted(p.name for p in folder.iterdir()))
    complete ['a.txt']
"""

from __future__ import annotations

import os
import re
import secrets
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from .._types import PathLike

__all__ = ["PARTIAL_MARKER", "partial_path", "commit", "atomic_write", "final_name_of", "remove_partial_files"]

# In the name of every temporary this module writes, and nowhere else.
PARTIAL_MARKER = ".ltnet-partial"
# ".<final name>.<token>.ltnet-partial<suffix>": the final name is what precedes the last token.
_PARTIAL_NAME = re.compile(r"^\.(?P<final>.+)\.[0-9a-f]{8}" + re.escape(PARTIAL_MARKER) + r"(\.[^.]*)?$")


def partial_path(path: PathLike) -> Path:
    """A fresh temporary name beside ``path`` (same folder, same suffix, :data:`PARTIAL_MARKER`)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}{PARTIAL_MARKER}{path.suffix}")


def commit(temporary: PathLike, path: PathLike) -> None:
    """Flush ``temporary`` to disk and rename it to ``path``, the last step of an atomic write
    (:func:`atomic_write` does it; a writer that cannot run in its block, such as a video
    written frame by frame, writes to :func:`partial_path` and calls this)."""
    # The data must be on disk before the rename: otherwise a power loss can leave an empty
    # file under the final name (delayed allocation). A kill alone could not.
    descriptor = os.open(temporary, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)
    os.replace(temporary, path)


@contextmanager
def atomic_write(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path to write ``path``'s content to; when the block ends without error,
    the temporary is flushed to disk and renamed to ``path`` (replacing any file there).

    On an error (a KeyboardInterrupt included) the temporary is removed and ``path`` is left as
    it was. A killed process leaves the temporary: :func:`remove_partial_files` cleans it.

    Args:
        path: the final file; its folder must exist.

    Raises:
        FileNotFoundError: the block wrote nothing to the temporary path.
        OSError: flushing or renaming failed.
    """
    final = Path(path)
    temporary = partial_path(final)
    try:
        yield temporary
        if not temporary.exists():
            raise FileNotFoundError(f"atomic_write: nothing was written for {final}")
        commit(temporary, final)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def final_name_of(name: str) -> str | None:
    """The final file name whose temporary is called ``name`` (see :func:`partial_path`), or
    None when ``name`` is not such a temporary.

    Example:
        >>> final_name_of(".desk_disp16.png.0a1b2c3d.ltnet-partial.png")
        'desk_disp16.png'
        >>> final_name_of("desk.png") is None
        True
    """
    match = _PARTIAL_NAME.match(name)
    return match["final"] if match else None


def remove_partial_files(folder: PathLike, final_names: Iterable[str] | None = None) -> list[Path]:
    """Delete the temporaries that a killed run left in ``folder`` (not its sub-folders).

    Args:
        folder: the output folder; a folder that does not exist holds none.
        final_names: only the temporaries of these final file names (``"desk.png"``): the files
            this process will write, so that processes sharing a folder leave each other's
            in-flight temporaries alone. Default: None, every temporary.

    Returns:
        the files deleted.
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    wanted = None if final_names is None else set(final_names)
    removed = []
    with os.scandir(folder) as entries:
        for entry in entries:
            if PARTIAL_MARKER not in entry.name:
                continue  # the common case, without the regular expression
            final = final_name_of(entry.name)
            if final is not None and (wanted is None or final in wanted) and entry.is_file(follow_symlinks=False):
                Path(entry.path).unlink(missing_ok=True)
                removed.append(Path(entry.path))
    return removed
