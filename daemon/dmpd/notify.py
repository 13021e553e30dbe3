"""systemd's notification protocol (sd_notify(3)) without libsystemd.

The service manager passes ``NOTIFY_SOCKET``: the path of an AF_UNIX datagram socket (a leading ``@`` means
the abstract namespace). A notification is one datagram of newline-separated ``KEY=VALUE`` assignments:
``READY=1``, ``STATUS=...``, ``WATCHDOG=1``, ``STOPPING=1``. ``WATCHDOG_USEC`` (and ``WATCHDOG_PID``, when
set, naming the process meant) give the watchdog interval; sd_watchdog_enabled(3) recommends pinging at half
of it. Outside systemd there is no socket and every call is a no-op returning False.

Written here rather than taken from a library: the protocol is one ``sendto`` and the Python bindings
(python-systemd) need libsystemd headers to build, which a fresh machine may not have.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    """Sends notifications to ``$NOTIFY_SOCKET`` (read once, at construction)."""

    def __init__(self, environ: os._Environ[str] | dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        path = env.get("NOTIFY_SOCKET", "")
        self._address: str | bytes | None = None
        if path.startswith("@"):
            self._address = b"\0" + path[1:].encode()
        elif path.startswith("/"):
            self._address = path
        self._sock: socket.socket | None = None
        self.watchdog_usec = _watchdog_usec(env)

    @property
    def enabled(self) -> bool:
        """True when a service manager listens."""
        return self._address is not None

    @property
    def watchdog_interval(self) -> float | None:
        """Seconds between WATCHDOG=1 pings (half of WATCHDOG_USEC), or None when no watchdog is armed."""
        return None if self.watchdog_usec is None else self.watchdog_usec / 2e6

    def notify(self, **fields: str | int) -> bool:
        """Send one datagram, ``notify(READY=1, STATUS="playing")``; False when there is no socket.

        Errors sending are swallowed (and reported by the return value): a service manager that went away
        must not take the daemon down with it.
        """
        if self._address is None:
            return False
        message = "\n".join(f"{k}={_one_line(v)}" for k, v in fields.items()).encode()
        try:
            if self._sock is None:
                # non-blocking: a service manager that does not read (a full queue) drops a ping rather
                # than stopping the daemon's event loop
                kind = socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
                self._sock = socket.socket(socket.AF_UNIX, kind)
            self._sock.sendto(message, self._address)
        except OSError:
            return False
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _one_line(v: str | int) -> str:
    # STATUS is one line by protocol; a newline would start a new (bogus) assignment.
    return str(v).replace("\n", " ")


def _watchdog_usec(env: os._Environ[str] | dict[str, str]) -> int | None:
    try:
        usec = int(env.get("WATCHDOG_USEC", ""))
    except ValueError:
        return None
    pid = env.get("WATCHDOG_PID")
    if pid and pid != str(os.getpid()):
        return None  # meant for another process (a parent that exec'd us, for instance)
    return usec if usec > 0 else None
