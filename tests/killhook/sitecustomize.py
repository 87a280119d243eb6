"""Test instrumentation for tests/test_kill.py, loaded by every Python process that has this folder first on
PYTHONPATH; inert unless ``GCMVS_KILL_WATCH`` is set.

Every file opened for writing below ``GCMVS_KILL_WATCH`` is appended to ``GCMVS_KILL_LOG`` (one path a
line, as opened: a temporary name for an atomic write). The first such open whose path matches the regular
expression ``GCMVS_KILL_AT`` (or the first rename of a file to such a path, for writers that make their
temporary file elsewhere) SIGKILLs the whole process group before it happens, as a cluster killing a job
does. The group is the one the test started (``start_new_session``); a process outside such a
group only kills itself.
"""

import os
import re
import signal
import sys

_WATCH = os.environ.get("GCMVS_KILL_WATCH")
if _WATCH:
    _ROOT = os.path.realpath(_WATCH) + os.sep
    _LOG = os.environ["GCMVS_KILL_LOG"]
    _AT = re.compile(os.environ["GCMVS_KILL_AT"]) if os.environ.get("GCMVS_KILL_AT") else None
    if os.getpgrp() == os.getpid() and "GCMVS_KILL_PGID" not in os.environ:
        os.environ["GCMVS_KILL_PGID"] = str(os.getpid())  # the leader: children inherit the group id
    _busy = []

    def _writing(mode, flags) -> bool:
        if isinstance(mode, str):
            return any(c in mode for c in "wxa+")
        return bool(isinstance(flags, int) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT))

    def _kill() -> None:
        if os.environ.get("GCMVS_KILL_PGID") == str(os.getpgrp()):
            os.killpg(os.getpgrp(), signal.SIGKILL)
        os.kill(os.getpid(), signal.SIGKILL)

    def _hook(event: str, args: tuple) -> None:
        if _busy or event not in ("open", "os.rename", "os.replace"):
            return
        if event != "open":  # a file made elsewhere (e.g. fsspec's temporary) moved in: a kill point only
            dst = args[1]
            if _AT is not None and isinstance(dst, str | bytes | os.PathLike):
                full = os.path.realpath(os.fsdecode(dst))
                if full.startswith(_ROOT) and _AT.search(full):
                    _kill()
            return
        path, mode, flags = args
        if not isinstance(path, str | bytes | os.PathLike) or not _writing(mode, flags):
            return
        _busy.append(1)  # the hook's own opens below raise the event again
        try:
            full = os.path.realpath(os.fsdecode(path))
            if not full.startswith(_ROOT):
                return
            fd = os.open(_LOG, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
            os.write(fd, (full + "\n").encode())
            os.close(fd)
            if _AT is not None and _AT.search(full):
                _kill()
        finally:
            _busy.clear()

    sys.addaudithook(_hook)
