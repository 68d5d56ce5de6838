"""Shared by the tests: the `jgran` command line run in this process, its output captured."""

import io
from contextlib import redirect_stderr, redirect_stdout

from jgran.cli import main


def run_cli(argv):
    """(exit code, stdout, stderr) of `jgran argv...`."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
    return code, out.getvalue(), err.getvalue()


def assert_picture(path, min_width=200, min_height=150, min_colours=8):
    """A PNG that is a picture: it opens, is at least this large, and is not one flat colour."""
    from PIL import Image

    with Image.open(path) as im:
        assert im.format == "PNG", im.format
        w, h = im.size
        assert w >= min_width and h >= min_height, (w, h)
        colours = im.convert("RGB").getcolors(maxcolors=1 << 20)
        assert colours is not None and len(colours) >= min_colours, f"{path}: {0 if colours is None else len(colours)} colours"
