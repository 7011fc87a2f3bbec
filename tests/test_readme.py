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


def _embedding_block() -> str:
    """The python block of the README's "Embedding the controller" section."""
    section = README.split("### Embedding the controller in another stack", 1)[1].split("\n#", 1)[0]
    (block,) = re.findall(r"```python\n(.*?)```", section, re.S)
    return block


def test_the_public_api_is_qpdual_all_each_name_loading_with_a_docstring():
    import qpdual

    assert set(qpdual.__all__) == {"__version__", *qpdual._EXPORTS}
    for name in qpdual._EXPORTS:
        value = getattr(qpdual, name)
        if callable(value):
            doc = (vars(value).get("__doc__") if isinstance(value, type) else value.__doc__) or ""
            # (a dataclass or NamedTuple without one gets its signature as __doc__)
            assert doc.strip() and not doc.startswith(f"{name}("), f"qpdual.{name} has no docstring"
        else:  # a constant: described in the package docstring, where help(qpdual) shows it
            assert re.search(rf"\b{name}\b", qpdual.__doc__ or ""), f"qpdual.{name} is not described"


def test_the_embedding_snippet_uses_only_documented_public_names():
    """Every import of the snippet is ``from qpdual import ...`` (no module path to know),
    each name in ``qpdual.__all__``; every method, property or field it reads on the
    objects they return is documented (its own docstring, or named in its class's)."""
    import ast
    import inspect
    import typing

    import qpdual

    tree = ast.parse(_embedding_block())
    names = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            assert all(not a.name.startswith("qpdual") for a in node.names), ast.unparse(node)
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("qpdual"):
            assert node.module == "qpdual", f"README imports from {node.module}: {ast.unparse(node)}"
            for alias in node.names:
                assert alias.name in qpdual.__all__, alias.name
                names[alias.asname or alias.name] = getattr(qpdual, alias.name)
    assert {"DualArmController", "ControllerConfig", "load_robot", "ensure_library"} <= set(names)

    def returned(value):
        """The class a call of ``value`` returns (a class itself, or a function's annotation)."""
        return value if inspect.isclass(value) else typing.get_type_hints(value).get("return")

    types = {}  # variable -> class, from `x = Name(...)` and `a, b = x.method(...)`
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Assign) and isinstance(node.value, ast.Call)):
            continue
        func, target = node.value.func, node.targets[0]
        if isinstance(func, ast.Name) and func.id in names and isinstance(target, ast.Name):
            types[target.id] = returned(names[func.id])
        elif (isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name)
              and func.value.id in types and isinstance(target, ast.Tuple)):
            result = typing.get_type_hints(getattr(types[func.value.id], func.attr)).get("return")
            for element, cls in zip(target.elts, typing.get_args(result)):
                types[element.id] = cls
    assert {"controller", "library", "robot", "transport", "command", "status"} <= set(types)
    used = {(n.value.id, n.attr) for n in ast.walk(tree)
            if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in types}
    assert ("controller", "step") in used and ("status", "message") in used
    undocumented = []
    for variable, attribute in sorted(used):
        cls = types[variable]
        member = inspect.getattr_static(cls, attribute, None)
        own = getattr(member, "__doc__", None) if callable(member) or isinstance(member, property) else None
        if own and not own.startswith("Alias for field number"):
            continue
        if f"``{attribute}``" not in (cls.__doc__ or ""):
            undocumented.append(f"{variable}.{attribute} ({cls.__name__})")
    assert undocumented == []


def test_the_embedding_loop_runs_as_a_newcomers_own_file_with_qpdual_installed_from_a_wheel(
        tmp_path, platform_wheel):
    """"Using qpdual in your project", followed literally: qpdual installed from a wheel of
    this checkout into a fresh environment, the README's loop saved as the newcomer's own
    file in an empty folder outside the repository and run there; it tracks its
    references and leaves nothing in that folder but its skill library."""
    import os
    import subprocess
    import sys

    from test_packaging import install_in_fresh_venv, run

    python = install_in_fresh_venv(tmp_path, platform_wheel)
    project = tmp_path / "my_project"
    project.mkdir()
    (project / "my_loop.py").write_text(_embedding_block(), encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MUJOCO_GL")}
    where = run(python, "-c", "import qpdual; print(qpdual.__file__)", cwd=project, env=env).strip()
    assert "site-packages" in where and not Path(where).is_relative_to(ROOT), where
    loop = subprocess.run([str(python), "my_loop.py"], cwd=project, env=env, capture_output=True, text=True,
                          timeout=600)
    assert loop.returncode == 0, loop.stderr
    assert loop.stdout.startswith("ok "), loop.stdout + loop.stderr
    assert "Traceback" not in loop.stderr and "Warning" not in loop.stderr, loop.stderr
    assert sorted(p.name for p in project.iterdir()) == ["my_loop.py", "qpdual-skills"]
