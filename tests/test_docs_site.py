"""The documentation site: `mkdocs build --strict` passes, and the API reference covers jgran's public names.

The strict build fails on a broken link or anchor, a page missing from the nav, or an API entry
(`::: jgran.x.y`) that does not resolve. It needs the docs extra (`pip install -e '.[docs]'`) and
is skipped without it.
"""

import ast
import importlib.util
import os
import re
import pathlib
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PLUGINS = ("mkdocs", "material", "mkdocstrings_handlers.python", "mkdocs_jupyter", "mkdocs_include_markdown_plugin", "mdx_truly_sane_lists")


def _missing_plugins():
    missing = []
    for name in PLUGINS:
        try:
            found = importlib.util.find_spec(name) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            missing.append(name)
    return missing


def _documented_names():
    """Names imported from `jgran` in the code blocks of docs/api/*.md (`from jgran import ...`)."""
    names = set()
    for page in sorted((ROOT / "docs" / "api").glob("*.md")):
        text = page.read_text(encoding="utf-8")
        for block in text.split("```python")[1:]:
            code = block.split("```")[0]
            for node in ast.walk(ast.parse(code)):
                if isinstance(node, ast.ImportFrom) and node.module == "jgran":
                    names.update(a.name for a in node.names)
    return names


def test_api_reference_lists_every_public_name():
    import jgran

    missing = sorted(set(jgran.__all__) - _documented_names())
    assert not missing, f"jgran.__all__ names with no page in docs/api/*.md: {missing}"


def test_every_reference_entry_has_a_docstring():
    """Each `::: jgran.x.y` of docs/api/*.md has a docstring (mkdocstrings renders an empty entry without a warning)."""
    griffe = pytest.importorskip("griffe", reason="the docs extra is not installed: pip install -e '.[docs]'")
    package = griffe.load("jgran", search_paths=[str(ROOT)], resolve_aliases=True)
    undocumented = []
    for page in sorted((ROOT / "docs" / "api").glob("*.md")):
        for line in page.read_text(encoding="utf-8").splitlines():
            if line.startswith("::: "):
                ident = line[4:].strip()
                obj = package if ident == "jgran" else package[ident.removeprefix("jgran.")]
                if obj.docstring is None or not obj.docstring.value.strip():
                    undocumented.append(f"{page.name}: {ident}")
    assert not undocumented, f"API entries without a docstring: {undocumented}"


def test_mkdocs_build_strict(tmp_path):
    missing = _missing_plugins()
    if missing:
        pytest.skip(f"the docs extra is not installed (missing {', '.join(missing)}): pip install -e '.[docs]'")
    site = tmp_path / "site"
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")  # no --quiet: it hides the warnings that --strict counts
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "mkdocs.yml"), "-d", str(site)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=300,
    )
    seconds = time.perf_counter() - start
    assert proc.returncode == 0, f"mkdocs build --strict failed after {seconds:.1f} s:\n{proc.stdout}\n{proc.stderr}"
    # the pages exist and carry what they are for: the reference rendered from a docstring, a notebook's cells
    solving = (site / "api" / "solving" / "index.html").read_text(encoding="utf-8")
    assert "Run model B from" in solving  # simulate's docstring
    notebook = (site / "notebooks" / "02_convection_rolls" / "index.html").read_text(encoding="utf-8")
    assert "initial_state" in notebook
    # equations render offline: arithmatex marks them, the bundled KaTeX (with its fonts) draws them, and no page
    # loads a math script from elsewhere
    index = (site / "index.html").read_text(encoding="utf-8")
    assert 'class="arithmatex"' in index and "\\partial_t \\rho" in index
    for page in (index, notebook):
        assert "javascripts/katex/katex.min.js" in page and "javascripts/katex-init.js" in page
    katex = site / "javascripts" / "katex"
    assert (katex / "katex.min.js").stat().st_size > 100_000 and (katex / "auto-render.min.js").is_file()
    assert len(list((katex / "fonts").glob("KaTeX_Main-Regular.woff2"))) == 1
    for html in site.rglob("*.html"):
        text = html.read_text(encoding="utf-8")
        assert not re.search(r"<script[^>]+src=\"https?://[^\"]*(mathjax|katex)", text, re.IGNORECASE), html
        # the whole site works offline: no script, style sheet or font from a CDN (the notebook pages' mermaid
        # import and empty MathJax loader are dropped by docs/hooks/site_links.py; theme font: false)
        cdn = re.findall(r"(?:src=|href=|import\()[\"'](https?://(?:cdn|fonts\.|unpkg|cdnjs)[^\"']*)", text)
        assert not cdn and '<script src="">' not in text, (html, cdn)
    assert (site / "reproduction" / "index.html").is_file() and (site / "getting-started" / "index.html").is_file()
    assert not (ROOT / ".cache").exists() or not any((ROOT / ".cache").glob("mkdocs-jupyter/*")), "the build wrote a cache into the repository"
