"""dmpd: teach a robot arm by showing it.

Subpackages: ``dmp`` (pure maths), ``vision`` (cameras, tracker, stereo), ``robot`` (MELFA MXT codec,
UDP driver, simulated controller), ``generator`` (the hard-timed playback process), ``bus`` (Zenoh keys
and payloads); ``learn``, ``motion``, ``store``, ``config`` and ``service`` (the asyncio daemon).
"""

__version__ = "0.1.0"
