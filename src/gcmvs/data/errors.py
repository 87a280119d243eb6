"""The one exception type for malformed MVS files."""

from __future__ import annotations

import os

__all__ = ["MVSFormatError"]


class MVSFormatError(ValueError):
    """A file exists but does not hold what its MVS format requires.

    Build it with :meth:`at` so that the message always names the file, the line when known, and what was
    expected. The plain one-argument constructor is kept so that the error survives pickling and DataLoader
    workers (which re-raise ``type(err)(message)``) with its type intact.

    Attributes:
        path: the offending file, or ``None`` when the error was rebuilt from its message alone.
        line: 1-based line number, or ``None`` when not applicable / unknown.
    """

    def __init__(self, message: str, *, path: str | None = None, line: int | None = None) -> None:
        super().__init__(message)
        self.path = path
        self.line = line

    @classmethod
    def at(cls, path: str | os.PathLike, problem: str, line: int | None = None) -> MVSFormatError:
        """The error with message ``"<path>, line <line>: <problem>"`` (line part only when known)."""
        path = os.fspath(path)
        where = path if line is None else f"{path}, line {line}"
        return cls(f"{where}: {problem}", path=path, line=line)
