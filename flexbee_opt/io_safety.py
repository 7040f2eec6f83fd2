"""Output checks and atomic writes for every file the CLI writes (docs/reliability.md).

- :func:`check_output_file` / :func:`check_output_dir`: run *before* any long computation; refuse
  an output equal to an input, a missing parent folder (never created), a file where a folder is
  wanted and the reverse. They raise :class:`OutputError`, whose message names the path.
  :func:`prepare_output_dir` checks, then creates the folder itself (never a missing parent).
- :class:`AtomicFile`: writes under a temporary name in the same folder and renames it into place
  (``os.replace``) when done, so a reader never sees half a file and an error leaves the old file
  untouched; ``commit()`` on an interrupt puts what was written so far into place. Text or binary
  (figures: ``plotting.save_figure`` streams ``savefig`` into it).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

#: Exit codes of the ``flexbee`` commands (docs/reliability.md).
EXIT_OK = 0
EXIT_USAGE = 2  #: bad input, parameters or output location: one line on stderr naming the problem
EXIT_UNAVAILABLE = 3  #: a requested optional feature is not installed (e.g. the NMPC's solver)
EXIT_INTERRUPTED = 130  #: Ctrl-C: what was computed is in place, marked incomplete


class OutputError(ValueError):
    """An output location that must not or cannot be written."""


def _same(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _refuse_inputs(path: Path, inputs: tuple[Path | None, ...], message: str) -> None:
    """OutputError(``message`` formatted with path and source) when ``path`` is one of ``inputs``."""
    for source in inputs:
        if source is not None and _same(path, Path(source)):
            raise OutputError(message.format(path=path, source=source))


def check_output_file(path: Path, inputs: tuple[Path | None, ...] = ()) -> Path:
    """``path`` may be written as a file: its folder exists, it is no folder and no input."""
    path = Path(path)
    _refuse_inputs(path, inputs, "output {path} is the input {source}: refusing to overwrite it")
    if path.is_dir():
        raise OutputError(f"output {path} is a folder, expected a file name")
    parent = path.parent
    if not parent.is_dir():
        raise OutputError(f"output folder {parent} does not exist (it is not created)")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"output folder {parent} is not writable")
    return path


def check_output_dir(path: Path, inputs: tuple[Path | None, ...] = ()) -> Path:
    """``path`` may hold output files: a folder, or a new name in an existing folder (then created)."""
    path = Path(path)
    _refuse_inputs(path, inputs, "output folder {path} is the input {source}")
    if path.exists() and not path.is_dir():
        raise OutputError(f"output {path} is a file, not a folder")
    if not path.exists() and not path.parent.is_dir():
        raise OutputError(f"output folder's parent {path.parent} does not exist (it is not created)")
    target = path if path.exists() else path.parent
    if not os.access(target, os.W_OK):
        raise OutputError(f"output folder {target} is not writable")
    return path


def prepare_output_dir(path: Path, inputs: tuple[Path | None, ...] = ()) -> Path:
    """:func:`check_output_dir`, then create the folder itself (never a missing parent)."""
    path = check_output_dir(path, inputs)
    path.mkdir(exist_ok=True)
    return path


class AtomicFile:
    """A file written under a temporary name beside ``path`` and renamed into place.

    ``with AtomicFile(path) as handle: ...`` commits on success and discards on an error (a failed
    commit discards too: no temporary file is left); :meth:`commit` may be called early (e.g. on
    Ctrl-C, to keep the rows so far). ``binary=True`` gives a bytes handle (figures, TOML).
    """

    def __init__(self, path: Path, *, newline: str | None = None, binary: bool = False):
        self.path = Path(path)
        descriptor, temporary = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        self._temporary = Path(temporary)
        self.handle = (os.fdopen(descriptor, "wb") if binary
                       else os.fdopen(descriptor, "w", newline=newline, encoding="utf-8"))
        self.done = False

    def commit(self) -> Path:
        if not self.done:
            try:
                self.handle.flush()
                os.fsync(self.handle.fileno())
                self.handle.close()
                os.chmod(self._temporary, 0o666 & ~_umask())
                os.replace(self._temporary, self.path)
            except BaseException:
                self.discard()
                raise
            self.done = True
        return self.path

    def discard(self) -> None:
        if not self.done:
            if not self.handle.closed:
                self.handle.close()
            self._temporary.unlink(missing_ok=True)
            self.done = True

    def __enter__(self):
        return self.handle

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.commit()
        else:
            self.discard()


@contextlib.contextmanager
def atomic_path(path: Path, suffix: str = ".part"):
    """A temporary path beside ``path`` for writers that take a file name (e.g. matplotlib's animation
    writers): renamed onto ``path`` (with the user's default file mode) when the block succeeds, removed
    when it raises."""
    path = Path(path)
    descriptor, temporary = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(descriptor)
    temporary = Path(temporary)
    try:
        yield temporary
        os.chmod(temporary, 0o666 & ~_umask())  # mkstemp's file is private (0600); the output is not
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def write_text_atomic(path: Path, text: str) -> Path:
    with AtomicFile(path) as handle:
        handle.write(text)
    return Path(path)


def write_bytes_atomic(path: Path, data: bytes) -> Path:
    """Binary content (TOML via tomli_w, PNG figures) under a temporary name, then renamed into place."""
    with AtomicFile(path, binary=True) as handle:
        handle.write(data)
    return Path(path)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
