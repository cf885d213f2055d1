"""One build at a time per cache folder: an advisory lock on ``build.lock`` in the folder.

The lock is the operating system's (``flock`` on POSIX, ``msvcrt.locking`` on Windows), so it
dies with its process: a lock file left by a killed build is simply taken over. The file
records who holds it (pid, host, what it builds) for the message another build shows: a build
of the same inputs waits for it (it would write the same files), one of other inputs refuses
rather than mixing two caches in one folder.
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from pathlib import Path
from typing import Callable

from .errors import BuildCancelled, CacheError

LOCK = "build.lock"
# Seconds between tries while waiting for a build of the same inputs.
_POLL = 0.2
# Windows locks byte ranges (and refuses reads of locked bytes): lock one byte far past the
# owner record, so others can still read who holds it.
_LOCK_BYTE = 1 << 20

if os.name == "nt":
    import msvcrt

    def _try_lock(fd) -> bool:
        os.lseek(fd, _LOCK_BYTE, os.SEEK_SET)
        try:
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
            return True
        except OSError:
            return False

    def _unlock(fd):
        os.lseek(fd, _LOCK_BYTE, os.SEEK_SET)
        msvcrt.locking(fd, msvcrt.LK_UNLCK, 1)
else:
    import fcntl

    def _try_lock(fd) -> bool:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            return False

    def _unlock(fd):
        fcntl.flock(fd, fcntl.LOCK_UN)


class BuildLock:
    """``with BuildLock(folder, inputs, describe):`` holds the folder's lock for a build of
    ``inputs`` (a hash); ``describe`` says in words what it builds."""

    def __init__(self, folder, inputs: str, describe: str, cancel: threading.Event | None = None,
                 notice: Callable[[str], None] | None = None):
        self.path = Path(folder) / LOCK
        self.owner = {"pid": os.getpid(), "host": socket.gethostname(), "inputs": inputs, "builds": describe,
                      "since": time.strftime("%Y-%m-%d %H:%M:%S")}
        self.cancel = cancel or threading.Event()
        self.notice = notice
        self._fd = None

    def __enter__(self):
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_BINARY", 0), 0o666)
        except OSError as e:
            raise CacheError(f"cannot create the build lock {self.path}: {e.strerror or e}") from None
        told = False
        while not _try_lock(fd):
            other = self._holder()
            if other.get("inputs") != self.owner["inputs"]:
                os.close(fd)
                raise CacheError(f"another build is writing into {self.path.parent} ({_who(other)}); wait for it to "
                                 "finish or cancel it, or build into another folder")
            if not told and self.notice is not None:
                self.notice(f"waiting for the build of the same cache by {_who(other)} to finish")
                told = True
            if self.cancel.wait(_POLL):
                os.close(fd)
                raise BuildCancelled("build cancelled while waiting for another build of the same cache")
        try:
            os.ftruncate(fd, 0)
            os.lseek(fd, 0, os.SEEK_SET)
            os.write(fd, json.dumps(self.owner).encode())
        except OSError:
            pass  # the lock holds without the record; others then read "another build"
        self._fd = fd
        return self

    def __exit__(self, *exc):
        fd, self._fd = self._fd, None
        try:
            _unlock(fd)
        finally:
            os.close(fd)

    def _holder(self) -> dict:
        """Who holds the lock, as recorded (the holder may still be writing it: try again)."""
        for _ in range(10):
            try:
                with open(self.path, "rb") as f:
                    record = json.loads(f.read(64 * 1024) or b"null")
                if isinstance(record, dict):
                    return record
            except (OSError, ValueError):
                pass
            time.sleep(0.05)
        return {}


def _who(owner: dict) -> str:
    if not owner:
        return "a build that has not said what it builds"
    return (f"pid {owner.get('pid')} on {owner.get('host')}, since {owner.get('since')}: "
            f"{owner.get('builds')}")
