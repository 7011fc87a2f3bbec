"""README.md's code runs as written: every ```python block executes, every `qpdual ...`
command line of its bash blocks parses and names files that exist (issue 16)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
PYTHON_BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)
BASH_BLOCKS = re.findall(r"```bash\n(.*?)```", README, re.S)


def _commands() -> list[str]:
    lines = [line.split("  #")[0].strip() for block in BASH_BLOCKS for line in block.splitlines()]
    return [line for line in lines if line.startswith("qpdual ")]


def test_the_readme_has_the_blocks_these_tests_run():
    assert len(PYTHON_BLOCKS) >= 1 and len(_commands()) >= 8


@pytest.mark.parametrize("index", range(len(PYTHON_BLOCKS)))
def test_readme_python_block_runs_as_written(index, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # a block's files (a skill library) land in a fresh folder
    exec(compile(PYTHON_BLOCKS[index], f"README.md python block {index}", "exec"), {"__name__": "__main__"})
    out = capsys.readouterr().out
    if "DualArmController" in PYTHON_BLOCKS[index]:
        assert out.startswith("ok "), out  # the embedding loop tracks its references


@pytest.mark.parametrize("line", _commands())
def test_readme_command_line_parses_and_its_files_exist(line):
    from qpdual.cli import build_parser

    words = shlex.split(line)[1:]
    args = build_parser().parse_args(words)  # argparse exits (SystemExit) on a bad option
    for word in words:
        if "/" in word and Path(word).suffix in (".csv", ".npz", ".yaml"):
            assert (ROOT / word).is_file(), f"{line}: {word} does not exist"
    assert callable(args.func)
