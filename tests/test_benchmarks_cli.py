"""The benchmark suite's entry point: `python -m benchmarks --list` names every section, and every
section's module parses its options (`--help`) without running anything (no section is run here)."""

import importlib
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/ is a folder of the repository, not installed
from benchmarks import SECTIONS  # noqa: E402
from benchmarks.__main__ import main  # noqa: E402


def test_list_names_every_section(capsys):
    assert main(["--list"]) == 0
    listed = [line.split()[0] for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert listed == list(SECTIONS)
    assert {"step", "sweep", "peers", "imex", "continuation", "maps", "fit", "first-result", "gpu"} <= set(listed)


def test_unknown_section_is_refused(capsys):
    assert main(["no-such-section"]) == 2
    assert "unknown section" in capsys.readouterr().err


@pytest.mark.parametrize("name", list(SECTIONS))
def test_section_parses_its_options(name, capsys):
    module = importlib.import_module(f"benchmarks.{SECTIONS[name][0]}")
    with pytest.raises(SystemExit) as e:
        module.main(["--help"])
    assert e.value.code == 0
    assert "--quick" in capsys.readouterr().out
