"""Numba set-up shared by every compiled kernel in robotd.

Compiled kernels are cached on disk so that only the very first start of robotd on a machine pays
the compile time. Numba's default cache sits beside the source files, which is not writable when
robotd is installed system-wide, so unless ``NUMBA_CACHE_DIR`` is already set (the systemd unit sets
it) the cache goes to ``$XDG_CACHE_HOME/robotd/numba`` (``~/.cache/robotd/numba`` by default).
The variable must be set before numba is imported, which is why every kernel module imports numba
through this module.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path


def _default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "robotd" / "numba"


if not os.environ.get("NUMBA_CACHE_DIR"):
    os.environ["NUMBA_CACHE_DIR"] = str(_default_cache_dir())

import numba  # noqa: E402  (must follow the cache directory set-up above)

#: Decorator for every hot loop: compiled once, cached on disk, and releasing the GIL so vision can
#: run in a worker thread without stalling the serial and control threads.
njit_cached = functools.partial(numba.njit, cache=True, nogil=True)

__all__ = ["njit_cached", "numba"]
