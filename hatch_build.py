"""Build hook: compile the controller's C kernels (src/qpdual/_kernels.c).

The kernels are one C file with no dependency but the Python headers (arrays cross by
the buffer protocol), compiled with the interpreter's own C compiler settings
(``sysconfig``; ``CC`` in the environment overrides the compiler). In an editable install the module is written next to its source; in a
wheel it is added as an artifact and the wheel is tagged for this platform.

Without a C compiler the build still succeeds (a warning says so) and the controller
runs its pure-Python composition, which gives the same QP (tested) more slowly. Set
``QPDUAL_REQUIRE_KERNELS=1`` to make a failed compilation an error instead.
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sysconfig
import warnings
from pathlib import Path

from hatchling.builders.hooks.plugin.interface import BuildHookInterface

SOURCE = Path("src/qpdual/_kernels.c")


def compile_kernels(root: Path) -> Path:
    """Compile the kernels in place; returns the path of the extension module."""
    source = root / SOURCE
    target = source.with_name("_kernels" + sysconfig.get_config_var("EXT_SUFFIX"))
    compiler = shlex.split(os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc")
    include = sysconfig.get_paths()["include"]
    command = compiler + ["-O3", "-fPIC", "-shared", "-std=c99", "-Wall", "-Werror",
                          "-fno-strict-aliasing", f"-I{include}", str(source),
                          "-o", str(target), "-lm"]
    try:
        result = subprocess.run(command, capture_output=True, text=True)
    except OSError as error:  # no such compiler
        raise RuntimeError(f"compiling {SOURCE} failed: cannot run the C compiler "
                           f"{compiler[0]!r} ({error}); set CC or install one") from error
    if result.returncode != 0:
        raise RuntimeError(f"compiling {SOURCE} failed ({' '.join(command)}):\n"
                           f"{result.stdout}{result.stderr}")
    return target


class CustomBuildHook(BuildHookInterface):
    def initialize(self, version: str, build_data: dict) -> None:
        if self.target_name != "wheel":
            return
        root = Path(self.root)
        try:
            target = compile_kernels(root)
        except RuntimeError as error:
            if os.environ.get("QPDUAL_REQUIRE_KERNELS") == "1":
                raise
            warnings.warn(f"qpdual: C kernels not built, the controller will use its "
                          f"pure-Python path: {error}")
            return
        build_data["pure_python"] = False
        build_data["infer_tag"] = True
        if version != "editable":
            relative = target.relative_to(root).as_posix()
            build_data["force_include"][relative] = f"qpdual/{target.name}"
