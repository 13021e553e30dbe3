"""Logging set-up for dmpd and its generator process: journald-friendly, quiet third parties.

Under systemd (``JOURNAL_STREAM`` is set when standard error is connected to the journal) every line starts
with its syslog priority, ``<3>`` error, ``<4>`` warning, ``<6>`` info, ``<7>`` debug (sd-daemon(3)): the
journal stores it as the entry's PRIORITY, so ``journalctl -u dmpd -p warning`` shows only what matters and
the level name is not repeated in the text. Elsewhere lines read ``LEVEL name: message``.

OpenCV writes its own ``[ WARN:0@...]`` lines to standard error (a camera index it cannot open, a codec
guess) unless ``OPENCV_LOG_LEVEL`` says otherwise; dmpd reports those conditions itself with a hint, so
OpenCV is set to errors only before it is imported (an operator's own ``OPENCV_LOG_LEVEL`` wins).
"""

from __future__ import annotations

import logging
import os
import sys

SYSLOG_PRIORITY = {
    logging.CRITICAL: 2,
    logging.ERROR: 3,
    logging.WARNING: 4,
    logging.INFO: 6,
    logging.DEBUG: 7,
}


class JournalFormatter(logging.Formatter):
    """``<N>name: message`` with N the syslog priority of the record's level."""

    def format(self, record: logging.LogRecord) -> str:
        prio = SYSLOG_PRIORITY.get(record.levelno, 6 if record.levelno < logging.WARNING else 3)
        text = super().format(record)
        # every line of a multi-line record (a traceback) carries the priority, or the journal splits it
        return "\n".join(f"<{prio}>{line}" for line in text.splitlines())


def under_journal(environ: dict[str, str] | os._Environ[str] | None = None) -> bool:
    return bool((os.environ if environ is None else environ).get("JOURNAL_STREAM"))


def quiet_third_parties() -> None:
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")


quiet_third_parties()  # at import: whoever imports dmpd.vision (which imports this first) gets it


def configure(level: str | int = "INFO", name: str = "%(name)s") -> None:
    """Configure the root logger once for this process (``name``: what each line is prefixed with)."""
    quiet_third_parties()
    handler = logging.StreamHandler(sys.stderr)
    if under_journal():
        handler.setFormatter(JournalFormatter(f"{name}: %(message)s"))
    else:
        handler.setFormatter(logging.Formatter(f"%(levelname)s {name}: %(message)s"))
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(level)
