"""The package-level import graph of dmpd, and every arrow in it that points the wrong way.

    python tools/import_graph.py            # this checkout
    python tools/import_graph.py DIR        # another checkout (an exported tree of an older commit, say)
    make graph

Reads the Python files under ``daemon/``, ``clients/`` and ``examples/`` as text (nothing is imported or
run) and prints one line a part: ``part [tier] -> the parts it imports``. Imports inside functions count
too: they load the code all the same. The tiers, lowest first, are the layers of docs/ARCHITECTURE.md:

- maths: the DMP, the motion record, learning and alignment: pure computation on arrays;
- adapters: the bus, the config, the store, the robot, the cameras, the generator, logs and systemd;
- wiring: the daemon (the bus wiring and the jobs it routes to);
- fixtures: what tests, benchmarks and the demo use and the product does not (``dmpd.testing``, the
  scene renderer);
- clients: the ``dmpctl`` package;
- programs: the examples and the demo, which use both packages.

An arrow from a part to a part of a higher tier points upwards: it is listed under ``upward:`` and the exit
code is 1. Arrows within a tier are allowed. The daemon package never imports the client package: such an
arrow is upward by these tiers.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

TIERS = ("maths", "adapters", "wiring", "fixtures", "clients", "programs")

PARTS: dict[str, str] = {
    "dmpd": "maths",  # the package itself: its version
    "dmpd.dmp": "maths",
    "dmpd.motion": "maths",
    "dmpd.learn": "maths",
    "dmpd.smoothing": "maths",
    "dmpd.align": "maths",
    "dmpd.bus": "adapters",
    "dmpd.config": "adapters",
    "dmpd.store": "adapters",
    "dmpd.files": "adapters",
    "dmpd.robot": "adapters",
    "dmpd.vision": "adapters",
    "dmpd.generator": "adapters",
    "dmpd.errors": "adapters",
    "dmpd.logs": "adapters",
    "dmpd.notify": "adapters",
    "dmpd.testing": "fixtures",
    "dmpd.vision.render": "fixtures",  # the synthetic scene for tests and the demo
    "dmpctl": "clients",
    "examples": "programs",
}
"""Each part and its tier; a module of ``dmpd`` not named here (``dmpd.service``, ...) is wiring."""

SOURCES = ("daemon", "clients", "examples")


def module_name(root: Path, path: Path) -> str:
    """``daemon/dmpd/bus/keys.py`` -> ``dmpd.bus.keys``; ``examples/demo.py`` -> ``examples.demo``."""
    rel = path.relative_to(root)
    parts = list(rel.with_suffix("").parts)
    if parts[0] in ("daemon", "clients"):
        parts = parts[1:]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def part_of(module: str) -> str | None:
    """The part a module belongs to (the longest name in PARTS it lies in), or None outside the project."""
    names = module.split(".")
    if names[0] not in ("dmpd", "dmpctl", "examples"):
        return None
    for n in range(len(names), 0, -1):
        prefix = ".".join(names[:n])
        if prefix in PARTS:
            if prefix == "dmpd" and len(names) > 1:
                return ".".join(names[:2])  # a module or package of its own: dmpd.service, ...
            return prefix
    return module


def tier_of(part: str) -> str:
    return PARTS.get(part, "wiring")


def imports_of(tree: ast.AST, module: str, is_package: bool, known: set[str]) -> set[str]:
    """The modules one file imports (absolute names; relative imports resolved). ``from pkg import x``
    imports the module ``pkg.x`` when there is one (``known``: the project's modules), else ``pkg``."""
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            for a in node.names:
                found.add(f"{name}.{a.name}" if f"{name}.{a.name}" in known else name)
    return found


def graph(root: Path) -> dict[str, set[str]]:
    """Part -> the parts it imports (itself left out)."""
    arrows: dict[str, set[str]] = {}
    files = [p for src in SOURCES if (root / src).is_dir() for p in sorted((root / src).rglob("*.py"))]
    known = {module_name(root, path) for path in files}
    for path in files:
        module = module_name(root, path)
        source = part_of(module)
        if source is None:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        targets = arrows.setdefault(source, set())
        for name in imports_of(tree, module, path.name == "__init__.py", known):
            target = part_of(name)
            if target is not None and target != source:
                targets.add(target)
    return arrows


def upward(arrows: dict[str, set[str]]) -> list[tuple[str, str]]:
    """The arrows from a part to a part of a higher tier."""
    rank = {t: i for i, t in enumerate(TIERS)}
    return sorted(
        (a, b) for a, targets in arrows.items() for b in targets if rank[tier_of(b)] > rank[tier_of(a)]
    )


def report(arrows: dict[str, set[str]]) -> list[str]:
    rank = {t: i for i, t in enumerate(TIERS)}
    lines = []
    for part in sorted(arrows, key=lambda p: (rank[tier_of(p)], p)):
        targets = sorted(arrows[part], key=lambda p: (rank[tier_of(p)], p))
        lines.append(f"{part} [{tier_of(part)}] -> {', '.join(targets) if targets else '(nothing)'}")
    up = upward(arrows)
    if up:
        lines.append("upward:")
        lines += [f"  {a} [{tier_of(a)}] -> {b} [{tier_of(b)}]" for a, b in up]
    else:
        lines.append("no upward arrow")
    return lines


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    root = Path(args[0]) if args else Path(__file__).resolve().parent.parent
    arrows = graph(root)
    print("\n".join(report(arrows)))
    return 1 if upward(arrows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
