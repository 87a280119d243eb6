"""The exception types of :mod:`gcmvs.data`: malformed MVS files and misconfigured dataset folders."""

from __future__ import annotations

import os

__all__ = ["DatasetLayoutError", "MVSFormatError"]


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


class DatasetLayoutError(ValueError):
    """A configured dataset folder is not set, missing, or not in the layout the dataset expects.

    Raised by the DataModule constructors (or at the start of ``setup`` for generated data), before any
    training starts. Build it with :meth:`at`: the one message names the config key, its value, the problem,
    what was expected and, when there is one, how to get it. The one-argument constructor keeps it picklable.

    Attributes:
        key: the config key (e.g. ``"data.root"``), or ``None`` when rebuilt from the message alone.
        value: the configured value (a path) when the message shows it, else ``None``.
    """

    def __init__(self, message: str, *, key: str | None = None, value: str | None = None) -> None:
        super().__init__(message)
        self.key = key
        self.value = value

    @classmethod
    def at(
        cls,
        key: str,
        problem: str,
        expected: str,
        hint: str | None = None,
        *,
        value: str | os.PathLike | None = None,
    ) -> DatasetLayoutError:
        """The error ``"<key>=<value>: <problem>. Expected <expected>. <hint>"`` (``=<value>`` when given)."""
        shown = None if value is None else os.fspath(value)
        where = key if shown is None else f"{key}={shown}"
        message = f"{where}: {problem}. Expected {expected}." + (f" {hint}" if hint else "")
        return cls(message, key=key, value=shown)
