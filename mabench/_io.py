"""Atomic file writes: every result, board, plot and checkpoint is written to a temporary file
in its own directory and renamed into place, so a reader (or a killed run) never sees half a file."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable, Iterable
from typing import Any

from mabench.errors import MabenchError


def _read_umask() -> int:
    mask = os.umask(0)  # the only way to read it; done once, at import
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def write_atomic(path: str, write: Callable[[str], Any], suffix: str = "") -> None:
    """Call ``write(tmp_path)`` on a fresh temporary path beside ``path``, then rename it to
    ``path``. ``suffix`` keeps a file type for writers that go by the name (``.png``)."""
    directory = os.path.dirname(os.path.abspath(path)) or "."
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=suffix)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp creates 0600; results are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str, text: str) -> None:
    def write(tmp):
        with open(tmp, "w") as fh:
            fh.write(text)

    write_atomic(path, write)


def write_json_atomic(path: str, data: Any) -> None:
    """JSON with one-space indentation and a final newline."""
    write_text_atomic(path, json.dumps(data, indent=1, sort_keys=False) + "\n")


def write_lines_atomic(path: str, records: Iterable[dict]) -> None:
    """JSON Lines: one record per line."""
    write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in records))


def save_figure_atomic(fig, path: str, dpi: int = 100) -> None:
    """The figure in the format its name says (PNG for a name without a suffix), atomically."""
    suffix = os.path.splitext(path)[1]
    fmt = suffix[1:].lower() or "png"
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=fmt), suffix=suffix)


def make_out_dir(path: str, flag: str = "--out") -> None:
    """Create the output directory ``path`` (and its parents), or fail with what stopped it."""
    try:
        os.makedirs(path, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise MabenchError(f"{flag} {path!r}: a part of the path is a file, not a directory") from None
    except OSError as exc:
        raise MabenchError(f"{flag} {path!r}: cannot create the directory: {exc.strerror}") from None
    _probe(path, f"{flag} {path!r}")


def _probe(directory: str, what: str) -> None:
    """Fail unless a file can be created in ``directory`` (``what`` names it in the message)."""
    try:
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".mabench-check-"):
            pass
    except OSError as exc:
        raise MabenchError(f"{what} is not writable: {exc.strerror}") from None


def check_writable(path: str, flag: str = "--out") -> None:
    """Fail early (before any episode) if ``path`` cannot be written."""
    if not path:
        raise MabenchError(f"{flag}: expected a file path, got an empty one")
    directory = os.path.dirname(os.path.abspath(path)) or "."
    if os.path.isdir(path):
        raise MabenchError(f"{flag} {path!r} is a directory; expected a file path")
    if path.endswith(("/", os.sep)):
        raise MabenchError(f"{flag} {path!r} names a directory (it ends with {path[-1]!r}); expected a file path")
    if os.path.exists(directory) and not os.path.isdir(directory):
        raise MabenchError(f"{flag} {path!r}: {directory!r} is a file, not a directory")
    if not os.path.isdir(directory):
        raise MabenchError(f"{flag} {path!r}: directory {directory!r} does not exist")
    _probe(directory, f"{flag} {path!r}")


@contextlib.contextmanager
def exclusive(lock_path: str, busy: str, remove: bool = False):
    """Hold the lock file ``lock_path`` while inside; if another process holds it, fail with
    ``busy``. ``remove``: delete the lock file on the way out (while still holding it)."""
    try:
        import fcntl
    except ImportError:  # not on this platform: no lock
        yield
        return
    with open(lock_path, "a") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise MabenchError(busy) from None
        try:  # a holder that removes the file on its way out may have unlinked the one just locked
            same = os.fstat(fh.fileno()).st_ino == os.stat(lock_path).st_ino
        except OSError:
            same = False
        if not same:  # another run holds (or is about to hold) the file now at that path
            fcntl.flock(fh, fcntl.LOCK_UN)
            raise MabenchError(busy)
        try:
            yield
        finally:
            if remove:
                with contextlib.suppress(OSError):
                    os.unlink(lock_path)
            fcntl.flock(fh, fcntl.LOCK_UN)
