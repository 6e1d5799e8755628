#!/usr/bin/env python3
"""Render the package's layer table into docs/guide/architecture.md from tests/test_layering.py.

The layering test is the one source of the table: its ``ALLOWED`` dict says what each layer
may import (the rule the test enforces), and its module docstring's table says what each layer
holds. Neither is imported: both are read with :mod:`ast` (``ALLOWED`` is evaluated from its
literal sets and the module-level set constants it is built from), so the script needs nothing
but the standard library.

    python scripts/render_layers.py          # rewrite the block in docs/guide/architecture.md
    python scripts/render_layers.py --check  # write nothing; exit 1 when the page differs

The block sits between ``<!-- layers (rendered by scripts/render_layers.py; do not edit) -->``
and ``<!-- /layers -->``; a page without both markers is an error (exit 2).
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SOURCE = REPO / "tests" / "test_layering.py"
PAGE = REPO / "docs" / "guide" / "architecture.md"
BEGIN = "<!-- layers (rendered by scripts/render_layers.py; do not edit) -->"
END = "<!-- /layers -->"

_SAFE_NODES = (ast.Expression, ast.Set, ast.Dict, ast.Constant, ast.Name, ast.Load, ast.BinOp, ast.BitOr,
               ast.Call, ast.Tuple, ast.List)


def _safe_eval(node: ast.expr, names: dict):
    """Evaluate a literal-ish expression (sets, dicts, strings, names bound earlier, ``|``, ``set()``)."""
    tree = ast.Expression(node)
    for sub in ast.walk(tree):
        if not isinstance(sub, _SAFE_NODES):
            raise ValueError(f"unsupported expression node {type(sub).__name__}")
        if isinstance(sub, ast.Call) and not (isinstance(sub.func, ast.Name) and sub.func.id == "set"):
            raise ValueError("only set() calls are supported")
    return eval(compile(tree, str(SOURCE), "eval"), {"__builtins__": {"set": set}}, dict(names))


def read_allowed(source: str) -> dict[str, set[str]]:
    """``ALLOWED`` of the layering test, in its order (bottom to top)."""
    names: dict = {}
    for stmt in ast.parse(source).body:
        if isinstance(stmt, ast.Assign) and len(stmt.targets) == 1 and isinstance(stmt.targets[0], ast.Name):
            target, value = stmt.targets[0].id, stmt.value
        elif isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name) and stmt.value is not None:
            target, value = stmt.target.id, stmt.value
        else:
            continue
        try:
            names[target] = _safe_eval(value, names)
        except (ValueError, NameError, TypeError):
            continue
    allowed = names.get("ALLOWED")
    if not isinstance(allowed, dict):
        raise SystemExit(f"render_layers: no ALLOWED dict found in {SOURCE.relative_to(REPO)}")
    return {str(k): set(v) for k, v in allowed.items()}


def _matching_paren(text: str, i: int) -> int:
    depth = 0
    for j in range(i, len(text)):
        if text[j] == "(":
            depth += 1
        elif text[j] == ")":
            depth -= 1
            if depth == 0:
                return j
    return len(text)


def _note(text: str) -> str:
    """What a layer holds, from the docstring's second column: the import list comes first; the
    note follows a ``:`` or sits in parentheses (a parenthesis followed by a comma annotates one
    import of the list: ``sbgrasp (registers the envs), grasp``)."""
    notes = []
    i = 0
    while i < len(text):
        ch = text[i]
        if ch == "`":  # skip inline literals: a colon inside one is not the note's start
            j = text.find("`", i + 1)
            i = len(text) if j < 0 else j + 1
            continue
        if ch == ":":
            notes.append(text[i + 1:].strip())
            break
        if ch == "(":
            j = _matching_paren(text, i)
            inner = text[i + 1:j].strip()
            rest = text[j + 1:].strip()
            if rest.startswith(","):
                item = text[:i].rstrip().split(",")[-1].strip()
                if re.fullmatch(r"[\w.]+", item):
                    item = f"``{item}``"
                notes.append(f"{item}: {inner}" if item else inner)
                i = j + 1
                continue
            if rest:
                inner = inner + rest if rest[0] in ";,." else f"{inner} {rest}"
            notes.append(inner)
            break
        i += 1
    return "; ".join(n for n in notes if n)


def read_notes(source: str) -> dict[str, str]:
    """Layer name -> what it holds, from the layering test's docstring table (RST simple table)."""
    doc = ast.get_docstring(ast.parse(source)) or ""
    lines = doc.splitlines()
    rules = [k for k, line in enumerate(lines) if re.fullmatch(r"=+\s+=+", line.strip())]
    if len(rules) < 2:
        return {}
    rows: list[tuple[str, list[str]]] = []
    for line in lines[rules[0] + 1:rules[1]]:
        if not line.strip():
            continue
        if line[0].isspace():
            if rows:
                rows[-1][1].append(line.strip())
            continue
        parts = re.split(r"\s{2,}", line.rstrip(), maxsplit=1)
        second = parts[1].strip() if len(parts) > 1 else ""
        rows.append((parts[0], [second] if second else []))
    notes: dict[str, str] = {}
    for first, parts in rows:
        note = _note(" ".join(parts))
        for name in re.findall(r"``([^`]+)``", first):
            notes[name] = note
    return notes


def _md(text: str) -> str:
    return text.replace("``", "`").replace("|", "\\|")


def render_table(source: str) -> str:
    allowed = read_allowed(source)
    notes = read_notes(source)
    order = list(allowed)
    rank = {name: k for k, name in enumerate(order)}
    lines = [
        "Generated from `tests/test_layering.py`: the imports are its `ALLOWED` table (the rule the test "
        "enforces: any other import of a sub-package fails it), the notes its docstring. Bottom to top:",
        "",
        "| layer | may import | what it holds |",
        "|---|---|---|",
    ]
    for name in order:
        deps = sorted(allowed[name], key=lambda d: (rank.get(d, len(rank)), d))
        may = ", ".join(f"`{d}`" for d in deps) if deps else "nothing of sbgrasp"
        label = "`sbgrasp` (the root `__init__`)" if name == "sbgrasp" else f"`{name}`"
        lines.append(f"| {label} | {may} | {_md(notes.get(name, ''))} |")
    return "\n".join(lines) + "\n"


def splice(page: str, block: str) -> str:
    start = page.find(BEGIN)
    end = page.find(END)
    if start < 0 or end < 0 or end < start:
        raise ValueError(f"{PAGE.relative_to(REPO)} lacks the markers {BEGIN!r} ... {END!r}")
    return page[:start + len(BEGIN)] + "\n" + block + page[end:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="write nothing; exit 1 when the page differs")
    args = parser.parse_args(argv)
    source = SOURCE.read_text(encoding="utf-8")
    page = PAGE.read_text(encoding="utf-8")
    try:
        new = splice(page, render_table(source))
    except ValueError as exc:
        print(f"render_layers: {exc}", file=sys.stderr)
        return 2
    if args.check:
        if new != page:
            print(f"render_layers: {PAGE.relative_to(REPO)} differs from tests/test_layering.py; "
                  "run `python scripts/render_layers.py`", file=sys.stderr)
            return 1
        return 0
    if new != page:
        PAGE.write_text(new, encoding="utf-8")
        print(f"wrote {PAGE.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
