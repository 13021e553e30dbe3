"""The largest classes and functions of dmpd by line count (read from the files, nothing imported).

    python tools/sizes.py            # this checkout, the 10 largest of each
    python tools/sizes.py DIR 20     # another checkout, the 20 largest

Counts the lines from a definition's first line (its decorators left out) to its last, docstrings and
comments included, for the files under ``daemon/``, ``clients/`` and ``examples/``.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

SOURCES = ("daemon", "clients", "examples")


def definitions(root: Path) -> list[tuple[int, str, str]]:
    """(lines, "class" or "def", ``path:Outer.name``) for every class, function and method."""
    rows: list[tuple[int, str, str]] = []

    def visit(node: ast.AST, where: str, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef):
                kind = "class" if isinstance(child, ast.ClassDef) else "def"
                lines = (child.end_lineno or child.lineno) - child.lineno + 1
                rows.append((lines, kind, f"{where}:{prefix}{child.name}"))
                visit(child, where, f"{prefix}{child.name}.")

    for src in SOURCES:
        for path in sorted((root / src).rglob("*.py")) if (root / src).is_dir() else []:
            visit(ast.parse(path.read_text(encoding="utf-8")), str(path.relative_to(root)), "")
    return rows


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    root = Path(args[0]) if args else Path(__file__).resolve().parent.parent
    most = int(args[1]) if len(args) > 1 else 10
    rows = definitions(root)
    for kind, title in (("class", "classes"), ("def", "functions and methods")):
        print(f"largest {title}:")
        for lines, _, name in sorted((r for r in rows if r[1] == kind), reverse=True)[:most]:
            print(f"  {lines:4d}  {name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
