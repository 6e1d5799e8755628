"""The user-facing pages: the README and the guide in docs/guide/.

- the layer table of docs/guide/architecture.md is what ``scripts/render_layers.py`` renders from
  ``tests/test_layering.py`` (``--check``);
- every relative link of README.md and docs/guide/*.md points to an existing file, and every
  ``#anchor`` into a Markdown page to one of its headings;
- README.md has at most 200 lines, and neither it nor a guide page says "session".

Fast (no simulator, no torch).
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs" / "guide").glob("*.md"))]

#: link targets another piece of work is writing; a missing one is allowed until it lands (an
#: existing one is checked like any other) -> who writes it
PENDING = {
}

_FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
_CODE = re.compile(r"`[^`\n]*`")
_LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")


def _load_render_layers():
    spec = importlib.util.spec_from_file_location("render_layers", REPO / "scripts" / "render_layers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _links(text: str) -> list[str]:
    text = _CODE.sub("", _FENCE.sub("", text))
    return _LINK.findall(text)


def _slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to hyphens."""
    s = re.sub(r"[`*_]", "", heading.strip().lower())
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def _anchors(path: Path) -> set[str]:
    text = _FENCE.sub("", path.read_text(encoding="utf-8"))
    return {_slug(m.group(1)) for m in re.finditer(r"^#{1,6}\s+(.+?)\s*#*\s*$", text, re.M)}


def test_layer_table_matches_the_layering_test():
    assert _load_render_layers().main(["--check"]) == 0, "run `python scripts/render_layers.py`"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_relative_links_point_to_existing_files(page):
    bad = []
    for target in _links(page.read_text(encoding="utf-8")):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto:
            continue
        path_part, _, anchor = target.partition("#")
        dest = page if not path_part else (page.parent / path_part).resolve()
        rel = dest.relative_to(REPO).as_posix() if dest.is_relative_to(REPO) else str(dest)
        if not dest.exists():
            if rel not in PENDING:
                bad.append(f"{target}: {rel} does not exist")
            continue
        if anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
            bad.append(f"{target}: no heading #{anchor} in {rel}")
    assert not bad, f"{page.relative_to(REPO)}: " + "; ".join(bad)


def test_readme_is_short():
    lines = (REPO / "README.md").read_text(encoding="utf-8").splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines (at most 200)"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(REPO)))
def test_no_session_word(page):
    hits = [f"line {k}" for k, line in enumerate(page.read_text(encoding="utf-8").splitlines(), 1)
            if re.search(r"session", line, re.I)]
    assert not hits, f"{page.relative_to(REPO)} says 'session' ({', '.join(hits)})"
