"""The Zenoh control bus: key names, payload parsing and validation, session configuration."""

from dmpd.bus.keys import Keys
from dmpd.bus.payloads import PayloadError

__all__ = ["Keys", "PayloadError"]
