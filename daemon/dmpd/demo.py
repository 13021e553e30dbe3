"""``make demo``: the whole story on the simulated robot (filled in as the pieces land)."""

from __future__ import annotations


def main() -> int:
    print("dmpd demo: the DMP engine, vision, MELFA simulator and daemon are being built.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
