"""A wheel built from the repository, installed in a fresh virtual environment, finds its
robot models and task files without the source tree."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import venv
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def run(*cmd, **kw) -> str:
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert proc.returncode == 0, f"{cmd[:4]} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def dependency_paths() -> list[str]:
    """The current interpreter's import roots, minus any that hold a qpdual package."""
    roots = []
    for entry in sys.path:
        p = Path(entry)
        if not entry or not p.is_dir() or (p / "qpdual" / "__init__.py").exists() or p == REPO:
            continue
        roots.append(str(p))
    return roots



def install_in_fresh_venv(tmp_path: Path, wheel: Path) -> Path:
    """A new venv with ``wheel`` installed (no dependencies); returns its python. It reuses
    this environment's dependencies (not its qpdual) instead of downloading them."""
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    run(sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--quiet", wheel)
    site = Path(run(python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])").strip())
    (site / "_test_dependencies.pth").write_text("\n".join(dependency_paths()) + "\n")
    return python


def test_wheel_installed_in_a_fresh_venv_finds_models_and_tasks(tmp_path, platform_wheel):
    wheels = [platform_wheel]
    assert "linux" in wheels[0].name or "macosx" in wheels[0].name or "win" in wheels[0].name, (
        f"{wheels[0].name}: the C kernels make the wheel platform-specific")
    python = install_in_fresh_venv(tmp_path, wheels[0])
    probe = textwrap.dedent(
        """
        import qpdual, qpdual.resources as r
        from pathlib import Path
        assert "site-packages" in qpdual.__file__, qpdual.__file__
        urdf, mjcf, tasks = r.icub_urdf(), r.icub_mjcf(), r.tasks_dir()
        assert Path(qpdual.__file__).parent in urdf.parents, urdf
        assert (tasks / "README.md").is_file()
        import pinocchio, mujoco
        m = pinocchio.buildModelFromUrdf(str(urdf))
        mj = mujoco.MjModel.from_xml_path(str(mjcf))
        from qpdual.robot import icub
        icub.load_dh_table()
        from qpdual import kernels  # compiled into the wheel by hatch_build.py
        assert kernels.AVAILABLE, kernels.UNAVAILABLE_REASON
        assert "site-packages" in kernels._module.__file__
        print(m.nq, mj.nq)
        """
    )
    out = run(python, "-c", probe, cwd=tmp_path)
    assert out.split() == ["17", "17"]


def test_wheel_without_a_c_compiler_is_pure_python_and_the_controller_still_runs(tmp_path):
    """No compiler: the build warns, the wheel is pure Python, and the controller runs its
    Python path (the kernels' specification); QPDUAL_REQUIRE_KERNELS=1 makes it an error."""
    import os

    env = {**os.environ, "CC": str(tmp_path / "no-such-compiler")}
    dist = tmp_path / "dist"
    run(sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
        "--quiet", "-w", dist, REPO, env=env)
    wheels = list(dist.glob("qpdual-*.whl"))
    assert len(wheels) == 1 and wheels[0].name.endswith("-py3-none-any.whl"), wheels
    strict = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                             "--no-build-isolation", "-w", tmp_path / "strict", REPO],
                            capture_output=True, text=True,
                            env={**env, "QPDUAL_REQUIRE_KERNELS": "1"})
    assert strict.returncode != 0
    assert "compiling src/qpdual/_kernels.c failed" in strict.stdout + strict.stderr
    python = install_in_fresh_venv(tmp_path, wheels[0])
    probe = textwrap.dedent(
        """
        import numpy as np
        from qpdual import kernels
        assert not kernels.AVAILABLE and "not compiled" in kernels.UNAVAILABLE_REASON
        from qpdual.control.controller import DualArmController, Grasp
        from qpdual.control.config import ControllerConfig
        from qpdual.robot import icub
        c = DualArmController(grasp=Grasp.palms_facing([-0.28, 0.0, 0.08], 0.24))
        assert c.backend.kernels is None
        command, status = c.step(icub.nominal_configuration(), np.zeros(17), {}, 0.0)
        assert np.all(np.isfinite(command.velocity))
        try:
            ControllerConfig(kernels="c") and DualArmController(
                grasp=Grasp.palms_facing([-0.28, 0.0, 0.08], 0.24), config=ControllerConfig(kernels="c"))
        except RuntimeError as error:
            print("refused:", error)
        """
    )
    out = run(python, "-c", probe, cwd=tmp_path)
    assert "refused: config.kernels: 'c' requested" in out
