"""The user pages: each within its size, none with a work-item number, a load average or a session word,
and every code block of the guides runs as written (tests/doc_examples.py; the blocks marked
``<!-- slow -->`` with ``-m slow``)."""

import re

import pytest

from doc_examples import REPO, blocks, run_page

GUIDE_LIMIT = 15_000  # bytes of Markdown per page
README_LIMIT = 10_000


def _pages():
    """Every Markdown page a user reads: the README, the site's pages and the root files the site includes."""
    docs = [p for p in sorted((REPO / "docs").rglob("*.md")) if "api" not in p.relative_to(REPO / "docs").parts[:1]]
    roots = [REPO / "README.md", REPO / "REPRODUCTION.md", REPO / "benchmarks" / "README.md"]
    return [p for p in roots + docs if p.name != "changelog.md"]


PAGES = _pages()
IDS = [str(p.relative_to(REPO)) for p in PAGES]

# what belongs in notes and the CHANGELOG, not in a user page
HISTORY = re.compile(
    r"\bissues? #?\d+|\bwork[- ]items?\b|\bload (average|avg)s?\b|\bload (of )?\d|\bsessions?\b|\btoday\b"
    r"|\bthis round\b|\bround \d\b|\byesterday\b",
    re.IGNORECASE,
)


@pytest.mark.parametrize("page", PAGES, ids=IDS)
def test_page_size(page):
    limit = README_LIMIT if page == REPO / "README.md" else GUIDE_LIMIT
    size = len(page.read_bytes())
    assert size <= limit, f"{page.relative_to(REPO)} is {size} bytes (limit {limit}): move measurements to a validation page"


@pytest.mark.parametrize("page", PAGES, ids=IDS)
def test_page_has_no_history_words(page):
    text = page.read_text(encoding="utf-8")
    hits = [f"line {text.count(chr(10), 0, m.start()) + 1}: {m.group(0)!r}" for m in HISTORY.finditer(text)]
    assert not hits, f"{page.relative_to(REPO)}: {hits} (history goes in the CHANGELOG)"


@pytest.mark.parametrize("notebook", sorted((REPO / "notebooks").glob("*.ipynb")), ids=lambda p: p.name)
def test_notebook_text_has_no_history_words(notebook):
    import json

    cells = json.loads(notebook.read_text(encoding="utf-8"))["cells"]
    text = "\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "markdown")
    hits = [m.group(0) for m in HISTORY.finditer(text)]
    assert not hits, f"{notebook.name}: {hits}"


def test_history_pattern_catches_what_it_should():
    for bad in ("This page covers issue 23.", "at load 6-8", "load average 3.1", "this session", "today's runs"):
        assert HISTORY.search(bad), bad
    for good in ("the fixed-bed load on the plate", "a session-free sentence".replace("session", "x"), "downloaded"):
        assert not HISTORY.search(good), good


EXAMPLE_PAGES = [p for p in PAGES if any(b.marker is None for b in blocks(p))]


@pytest.mark.parametrize("page", EXAMPLE_PAGES, ids=[str(p.relative_to(REPO)) for p in EXAMPLE_PAGES])
def test_page_examples_run(page):
    run_page(page, echo=lambda *a: None)


SLOW_PAGES = [p for p in PAGES if any(b.marker == "slow" for b in blocks(p))]


@pytest.mark.slow
@pytest.mark.parametrize("page", SLOW_PAGES, ids=[str(p.relative_to(REPO)) for p in SLOW_PAGES])
def test_page_examples_run_slow(page):
    run_page(page, slow=True, echo=lambda *a: None)
