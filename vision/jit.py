"""Numba set-up shared by every compiled kernel in robotd.

Compiled kernels are cached on disk so that only the very first start of robotd on a machine pays
the compile time. Numba's default cache sits beside the source files, which is not writable when
robotd is installed system-wide, so unless ``NUMBA_CACHE_DIR`` is already set (the systemd unit sets
it) the cache goes to ``$XDG_CACHE_HOME/robotd/numba`` (``~/.cache/robotd/numba`` by default).
The variable must be set before numba is imported, which is why every kernel module imports numba
through this module.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, overload


def _default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "robotd" / "numba"


if not os.environ.get("NUMBA_CACHE_DIR"):
    os.environ["NUMBA_CACHE_DIR"] = str(_default_cache_dir())

import numba  # noqa: E402  (must follow the cache directory set-up above)

_Function = TypeVar("_Function", bound=Callable[..., Any])


@overload
def njit_cached(function: _Function, /) -> _Function: ...
@overload
def njit_cached(function: None = None, /, **options: Any) -> Callable[[_Function], _Function]: ...
def njit_cached(function: Callable[..., Any] | None = None, /, **options: Any) -> Any:
    """Decorator for every hot loop: compiled once, cached on disk, and releasing the GIL so vision
    can run in a worker thread without stalling the serial and control threads.

    ``@njit_cached`` or ``@njit_cached(**numba_options)`` (e.g. ``error_model="numpy"``), as
    ``numba.njit`` with ``cache=True, nogil=True``. Typed as returning the Python function, so
    type checkers see a kernel's own signature instead of numba's dispatcher.
    """
    decorator = numba.njit(cache=True, nogil=True, **options)

    def register(python_function: Callable[..., Any]) -> Any:
        kernel = decorator(python_function)
        KERNELS.append(kernel)
        return kernel

    return register if function is None else register(function)


KERNELS: list[Any] = []
"""Every kernel made by :func:`njit_cached`, in definition order (numba dispatchers): what the
daemon's warm-up must have compiled or loaded (``robotd.warm_up`` checks it)."""


def _kernel_name(kernel: Any) -> str:
    """``module.qualname`` of a kernel's Python function, e.g. ``robotd.vision.edges._nms_pass``."""
    return f"{kernel.py_func.__module__}.{kernel.py_func.__qualname__}"


def compiled_signatures() -> dict[str, int]:
    """How many type signatures each registered kernel has compiled or loaded so far, by ``module.qualname``.

    A kernel's count grows when it is first called with new argument types; comparing two snapshots
    shows what compiled (or was loaded from the cache) in between.
    """
    counts: dict[str, int] = {}
    for kernel in KERNELS:
        name = _kernel_name(kernel)
        counts[name] = counts.get(name, 0) + len(kernel.signatures)
    return counts


def new_kernels(before: dict[str, int]) -> list[str]:
    """Kernels (by name) that compiled or loaded a type signature since the snapshot ``before``
    (:func:`compiled_signatures`)."""
    return sorted(name for name, count in compiled_signatures().items() if count > before.get(name, 0))


__all__ = ["KERNELS", "compiled_signatures", "new_kernels", "njit_cached", "numba"]
