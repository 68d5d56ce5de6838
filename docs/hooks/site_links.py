"""mkdocs hook: links from the docs pages to Markdown files outside docs/ go to their site page.

The docs pages and README.md link to REPRODUCTION.md and benchmarks/README.md as files of the
repository (which is what GitHub shows). On the site those files are pages (reproduction.md and
benchmarks.md include them), so such a link is pointed at the page, anchor kept. A link to a
folder (e.g. docs/figures/reproduce/) has no page on the site: its text stays, as code, unlinked.
Any other link outside docs/ is left alone, so the strict build still fails on it.
"""

import os
import posixpath
import re

# repository file (relative to the repository root) -> site page (relative to docs/)
PAGES = {"REPRODUCTION.md": "reproduction.md", "benchmarks/README.md": "benchmarks.md", "README.md": "getting-started.md",
         "CHANGELOG.md": "changelog.md"}

_LINK = re.compile(r"(!?)\[([^\]]*)\]\(([^)\s]+)\)")


def on_page_markdown(markdown, page, config, files):
    docs_dir = os.path.abspath(config["docs_dir"])
    root = os.path.dirname(docs_dir)
    page_dir = os.path.dirname(os.path.join(docs_dir, page.file.src_path))

    def fix(m):
        bang, text, target = m.groups()
        if bang or "://" in target or target.startswith(("#", "mailto:")):
            return m.group(0)
        path, _, anchor = target.partition("#")
        if not path:
            return m.group(0)
        full = os.path.normpath(os.path.join(page_dir, path))
        rel_root = os.path.relpath(full, root).replace(os.sep, "/")
        if rel_root in PAGES and not full.startswith(docs_dir + os.sep):
            new = posixpath.relpath(PAGES[rel_root], posixpath.dirname(page.file.src_uri) or ".")
            return f"[{text}]({new}{'#' + anchor if anchor else ''})"
        if os.path.isdir(full):
            return text if text.startswith("`") else f"`{text}`"
        return m.group(0)

    return _LINK.sub(fix, markdown)


# The notebook pages (mkdocs-jupyter's nbconvert template) carry a script that would import mermaid from a
# CDN if a page had a diagram, and an empty MathJax loader (custom_mathjax_url ""): the notebooks have no
# diagram and their equations are rendered by the bundled KaTeX, so both are dropped and the site needs no
# network. A script block is found by what it holds, so another template only leaves them in place.
_SCRIPTS = re.compile(r"<script\b[^>]*>(?:(?!</script>).)*?</script>\s*", re.DOTALL)
_EMPTY_LOADER = re.compile(r'<!-- Load mathjax -->\s*<script src="">\s*</script>\s*')


def _offline(block):
    body = block.group(0)
    if "cdnjs.cloudflare.com/ajax/libs/mermaid" in body or "init_mathjax" in body:
        return ""
    return body


def on_post_page(output, page, config):
    if not page.file.src_uri.endswith(".ipynb"):
        return output
    return _SCRIPTS.sub(_offline, _EMPTY_LOADER.sub("", output))
