"""The code blocks of a documentation page, run as written.

A page's blocks run in order, in one fresh temporary directory per page (holding a link ``docs`` to the
repository's docs/, so committed data files are found as from a clone), and its ``python`` blocks share one
namespace. In ``bash``/``console``/``sh`` blocks every command that starts with ``jgran`` is run, in-process,
through ``jgran.cli.main`` (a leading ``$`` is dropped, ``\\`` continuations joined); other lines (``pip``,
``python script.py``, shell set-up) are not run. A block is skipped by a marker on the line just above its fence:

- ``<!-- slow -->``: runs only with ``--slow`` (``pytest -m slow tests/test_docs_examples.py``);
- ``<!-- not run: REASON -->``: needs what a test machine lacks (a GPU, LAMMPS, a cluster, a file the user has).

Command line, to check a page while writing it::

    python tests/doc_examples.py docs/run.md [--slow] [--list]
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHELL_LANGS = {"bash", "console", "sh", "shell"}
RUN_LANGS = SHELL_LANGS | {"python", "py"}
FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})\s*(?P<lang>[\w+-]*)")
MARKER = re.compile(r"^\s*<!--\s*(?P<kind>slow|not run)\b:?\s*(?P<why>.*?)\s*-->\s*$")


@dataclass
class Block:
    page: Path
    line: int  # 1-based line of the opening fence
    lang: str
    code: str
    marker: str | None  # None, "slow" or "not run"

    @property
    def where(self) -> str:
        return f"{self.page}:{self.line}"

    def commands(self) -> list[str]:
        """The jgran commands of a shell block, continuations joined."""
        joined, cmds = [], []
        for raw in self.code.splitlines():
            line = raw.strip()
            if joined:
                joined.append(line.rstrip("\\").strip())
                if not line.endswith("\\"):
                    cmds.append(" ".join(joined))
                    joined = []
                continue
            if line.startswith("$ "):
                line = line[2:].strip()
            if line.startswith("jgran ") or line == "jgran":
                if line.endswith("\\"):
                    joined = [line.rstrip("\\").strip()]
                else:
                    cmds.append(line)
        if joined:
            cmds.append(" ".join(joined))
        return [c.split(" #")[0].strip() for c in cmds]


def blocks(page: Path) -> list[Block]:
    """Every fenced block of `page` in a language that runs, with the marker above it."""
    lines = Path(page).read_text().splitlines()
    out, i = [], 0
    while i < len(lines):
        m = FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        indent, fence, lang = m["indent"], m["fence"], m["lang"].lower()
        body, j = [], i + 1
        while j < len(lines) and not lines[j].strip().startswith(fence):
            body.append(lines[j][len(indent):] if lines[j].startswith(indent) else lines[j].lstrip())
            j += 1
        prev = next((lines[k] for k in range(i - 1, -1, -1) if lines[k].strip()), "")
        mk = MARKER.match(prev)
        if lang in RUN_LANGS:
            out.append(Block(Path(page), i + 1, lang, "\n".join(body) + "\n", mk["kind"] if mk else None))
        i = j + 1
    return out


def run_page(page: Path, slow: bool = False, echo=print) -> list[tuple[Block, float]]:
    """Run the blocks of `page` (those marked slow too if `slow`); return (block, seconds) of each run.

    A failing block raises, naming the page and line."""
    from jgran.cli import main as jgran_main

    page = Path(page).resolve()
    ran, namespace = [], {"__name__": "__doc_example__"}
    old_cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="jgran-doc-") as tmp:
        os.symlink(REPO / "docs", Path(tmp) / "docs")
        os.chdir(tmp)
        try:
            for block in blocks(page):
                if block.marker == "not run" or (block.marker == "slow" and not slow):
                    continue
                t0 = time.perf_counter()
                if block.lang in SHELL_LANGS:
                    for cmd in block.commands():
                        echo(f"  $ {cmd}")
                        try:
                            rc = jgran_main(shlex.split(cmd)[1:])
                        except SystemExit as e:  # argparse errors exit
                            rc = e.code
                        if rc not in (0, None):
                            raise AssertionError(f"{block.where}: `{cmd}` exited with {rc}")
                else:
                    try:
                        exec(compile(block.code, block.where, "exec"), namespace)
                    except Exception as e:
                        raise AssertionError(f"{block.where}: the python block failed: {type(e).__name__}: {e}") from e
                dt = time.perf_counter() - t0
                ran.append((block, dt))
                echo(f"{block.where} ({block.lang}) {dt:.1f} s")
        finally:
            os.chdir(old_cwd)
            import matplotlib.pyplot as plt

            plt.close("all")
    return ran


def _cli(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pages", nargs="+", type=Path)
    ap.add_argument("--slow", action="store_true", help="run the blocks marked <!-- slow --> too")
    ap.add_argument("--list", action="store_true", help="list the blocks and their markers, run nothing")
    a = ap.parse_args(argv)
    os.environ.setdefault("MPLBACKEND", "Agg")
    import jax

    jax.config.update("jax_enable_x64", True)
    for page in a.pages:
        if a.list:
            for b in blocks(page):
                print(f"{b.where} {b.lang} {b.marker or 'runs'} {len(b.code.splitlines())} lines")
            continue
        t0 = time.perf_counter()
        ran = run_page(page, slow=a.slow)
        print(f"{page}: {len(ran)} blocks ran in {time.perf_counter() - t0:.1f} s")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    sys.exit(_cli())
