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
