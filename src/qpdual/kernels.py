"""The controller's C kernels (``_kernels.c``), when they were compiled at install.

``pip install`` compiles ``src/qpdual/_kernels.c`` with the interpreter's C
compiler (``hatch_build.py``). Every kernel has a pure-Python twin, which is the
specification: ``tests/control/test_kernels.py`` checks that both give the same QP,
references and commands. :attr:`ControllerConfig.kernels` chooses: ``"auto"`` (C when
available), ``"c"`` (an error if not compiled) or ``"python"``.
"""

from __future__ import annotations

#: ABI version the Python side expects (``KERNELS_ABI`` in ``_kernels.c``).
ABI = 7

try:
    from qpdual import _kernels as _module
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


def resolve(choice: str):
    """The kernel module for :attr:`ControllerConfig.kernels` ``choice``, or ``None`` for
    the pure-Python path. Raises ``RuntimeError`` for ``"c"`` when they are unavailable."""
    if choice == "python":
        return None
    if choice == "c" and _module is None:
        raise RuntimeError(f"config.kernels: 'c' requested but {UNAVAILABLE_REASON}")
    return _module
