"""A disk that refuses writes the way the kernel does, at the store's boundary with the operating system
(``dmpd.store.FS``): ENOSPC once its free bytes are used up (a short write, then the error), EROFS or EACCES
on every call that creates, renames, removes or writes a file. Real files are written until then.

No unprivileged test can fill a real disk or mount one read-only (and root ignores permissions), so the
errors are injected where the kernel would return them, with the kernel's errno and message."""

from __future__ import annotations

import errno
import json
import os
from pathlib import Path
from typing import Any

from dmpd import store


class Disk:
    """``free``: bytes that can still be written (None: unlimited); ``refuse``: the errno name (EROFS,
    EACCES) every change gets."""

    def __init__(self, free: int | None = None, refuse: str | None = None) -> None:
        self.free = free
        self.refuse = refuse

    def state(self) -> tuple[int | None, str | None]:
        return self.free, self.refuse

    def used(self, n: int) -> None:
        if self.free is not None:
            self.free -= n

    def _refused(self, what: Any) -> None:
        _, refuse = self.state()
        if refuse:
            code = getattr(errno, refuse)
            raise OSError(code, os.strerror(code), str(what))

    def install(self) -> None:
        fs = store.FS
        real_mkstemp, real_write = fs.mkstemp, fs.write
        real_replace, real_unlink, real_chmod, real_fsync = fs.replace, fs.unlink, fs.chmod, fs.fsync

        def mkstemp(*a: Any, **kw: Any) -> tuple[int, str]:
            self._refused(kw.get("dir", ""))
            return real_mkstemp(*a, **kw)

        def write(fd: int, data: Any) -> int:
            self._refused(fd)
            free, _ = self.state()
            if free is not None:
                if free <= 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                data = data[:free]
            n = real_write(fd, data)
            self.used(n)
            return n

        def replace(src: Any, dst: Any) -> None:
            self._refused(dst)
            real_replace(src, dst)

        def unlink(path: Any) -> None:
            self._refused(path)
            real_unlink(path)

        def chmod(path: Any, mode: int) -> None:
            self._refused(path)
            real_chmod(path, mode)

        fs.mkstemp, fs.write, fs.replace, fs.unlink, fs.chmod, fs.fsync = (
            mkstemp,
            write,
            replace,
            unlink,
            chmod,
            real_fsync,
        )


class DiskFile(Disk):
    """A Disk whose state lives in a JSON file ``{"free": n or null, "refuse": "EROFS" or null}``, so that a
    test can change the disk of a daemon running in another process."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        super().__init__()
        self.path = Path(path)

    def state(self) -> tuple[int | None, str | None]:
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return None, None
        return data.get("free"), data.get("refuse")

    def used(self, n: int) -> None:
        free, refuse = self.state()
        if free is not None:
            self.set(free=free - n, refuse=refuse)

    def set(self, free: int | None = None, refuse: str | None = None) -> None:
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps({"free": free, "refuse": refuse}))
        os.replace(tmp, self.path)
