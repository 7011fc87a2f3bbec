"""The controller's C kernels (``_kernels.c``), when they were compiled at install.

``pip install`` compiles ``src/qpdual/_kernels.c`` with the interpreter's C
compiler (``hatch_build.py``). Every kernel has a pure-Python twin, which is the
specification: ``tests/control/test_kernels.py`` checks that both give the same QP,
references and commands. The one exception is the QP solver ``DenseQP`` (solver
``"goldfarb_idnani"`` of :mod:`qpdual.control.qp`, the default when the kernels are in
use), whose twin is another solver, DAQP: ``tests/control/test_dense_qp.py`` checks that
both give the same solutions and commands (to 1e-9) and the same infeasibility verdicts.

One switch chooses, everywhere (controller, both backends, the constraint rows, the
skills' DMP step and obstacle coupling), through :func:`resolve`:

- :attr:`ControllerConfig.kernels <qpdual.control.config.ControllerConfig.kernels>`:
  ``"c"`` (an error if not compiled), ``"python"``, or ``"auto"`` (the default), which
  defers to
- the environment variable ``QPDUAL_KERNELS``, with the same three values; unset or
  ``"auto"``: the C kernels when compiled, else Python. (The skills, which have no
  config, read it when :mod:`qpdual.skills.dmp` is imported.)

Any number of joints up to :data:`MAX_N` (64); the obstacle and self-collision kernels,
and the composer's own hand kinematics, take any revolute joint axis (a model with other
joints runs their Python path, or Pinocchio's kinematics, and says why in the log).

Data layouts: the flat vectors Python fills for the kernels are defined once, in
``_kernels.c``, and exported as :data:`LAYOUTS`; :func:`pack` builds them by field name.
:data:`ABI` then guards only the call protocol (arguments and their meaning).
"""

from __future__ import annotations

import importlib
import os
from typing import Any

import numpy as np

#: ABI version the Python side expects (``KERNELS_ABI`` in ``_kernels.c``).
ABI = 10

#: The environment variable of :func:`resolve` (``"auto"``, ``"c"`` or ``"python"``).
ENVIRONMENT_VARIABLE = "QPDUAL_KERNELS"

CHOICES = ("auto", "c", "python")

try:
    # (imported by name: the compiled module has no stub for type checkers)
    _module: Any = importlib.import_module("qpdual._kernels")
except ImportError as error:  # not compiled (no C compiler at install)
    _module = None
    UNAVAILABLE_REASON = f"qpdual._kernels is not compiled ({error}); reinstall with a C compiler"
else:
    if getattr(_module, "ABI", None) != ABI:
        UNAVAILABLE_REASON = (f"qpdual._kernels is stale (ABI {getattr(_module, 'ABI', None)}, "
                              f"expected {ABI}): reinstall (pip install -e .)")
        _module = None
    else:
        UNAVAILABLE_REASON = ""

#: True when the compiled kernels can be used.
AVAILABLE: bool = _module is not None

#: The largest joint count the kernels take (their stack buffers are sized by it).
MAX_N: int = getattr(_module, "MAX_N", 64)

#: ``{layout: {field: (offset, size)}}`` of the kernels' flat float64 vectors, ``size`` an
#: int or the name of the field that holds it (``"rest": (24, "n")``); empty when the
#: kernels are unavailable (only they read these vectors).
LAYOUTS: dict[str, dict[str, tuple[int, Any]]] = dict(getattr(_module, "LAYOUTS", {}) or {})


def choice_from_environment() -> str:
    """``QPDUAL_KERNELS`` (default ``"auto"``); raises ``ValueError`` for another value."""
    value = os.environ.get(ENVIRONMENT_VARIABLE, "auto").strip().lower() or "auto"
    if value not in CHOICES:
        raise ValueError(f"{ENVIRONMENT_VARIABLE}={os.environ[ENVIRONMENT_VARIABLE]!r}: expected "
                         f"one of {', '.join(CHOICES)}")
    return value


def resolve(choice: str = "auto"):
    """The kernel module for :attr:`ControllerConfig.kernels` ``choice``, or ``None`` for
    the pure-Python path. ``"auto"`` defers to ``QPDUAL_KERNELS`` (module docstring).
    Raises ``RuntimeError`` for ``"c"`` when they are unavailable."""
    if choice not in CHOICES:
        raise ValueError(f"config.kernels: expected one of {', '.join(CHOICES)}, got {choice!r}")
    source = "config.kernels"
    if choice == "auto":
        choice = choice_from_environment()
        source = ENVIRONMENT_VARIABLE
    if choice == "python":
        return None
    if choice == "c" and _module is None:
        raise RuntimeError(f"{source}: 'c' requested but {UNAVAILABLE_REASON}")
    return _module


def layout_size(layout: str, **counts: int) -> int:
    """The length of a ``layout`` vector; ``counts`` gives the fields that size others."""
    total = 0
    for offset, size in LAYOUTS[layout].values():
        total = max(total, offset + (counts[size] if isinstance(size, str) else size))
    return total


def pack(layout: str, out: np.ndarray | None = None, **fields) -> np.ndarray:
    """The float64 vector of ``layout`` (:data:`LAYOUTS`) with every field set by name
    (scalars or arrays, flattened row-major), into ``out`` when given. Raises
    ``ValueError`` naming a missing, unknown or wrongly sized field."""
    if _module is None:
        raise RuntimeError(f"kernels.pack: {UNAVAILABLE_REASON}")
    spec = LAYOUTS.get(layout)
    if spec is None:
        raise ValueError(f"kernels.pack: unknown layout {layout!r} (known: {', '.join(LAYOUTS)})")
    missing = [name for name in spec if name not in fields]
    unknown = [name for name in fields if name not in spec]
    if missing or unknown:
        raise ValueError(f"kernels.pack({layout!r}): missing fields {missing}, unknown fields "
                         f"{unknown}")
    values = {name: np.asarray(value, dtype=float).reshape(-1) for name, value in fields.items()}
    counts = {}
    for name, (_, size) in spec.items():
        if isinstance(size, str):
            count = values[size]
            if count.size != 1 or count[0] != int(count[0]):
                raise ValueError(f"kernels.pack({layout!r}): {size}: expected an int (it sizes {name})")
            counts[size] = int(count[0])
    length = layout_size(layout, **counts)
    if out is None:
        out = np.zeros(length)
    elif out.shape != (length,):
        raise ValueError(f"kernels.pack({layout!r}): out: expected shape ({length},), got {out.shape}")
    for name, (offset, size) in spec.items():
        size = counts[size] if isinstance(size, str) else size
        value = values[name]
        if value.size != size:
            raise ValueError(f"kernels.pack({layout!r}): {name}: expected {size} values, got {value.size}")
        out[offset:offset + size] = value
    return out
