"""Optional compilation of the per-sample kernels of the online loops.

The estimator and the end-effector controller run their linear algebra once per
controller sample inside Exudyn's integration; in numpy most of that time is call
overhead on 21 x 21 matrices. With numba installed (``pip install lambda-exu[fast]``)
the kernels below are compiled once (cached on disk beside the sources) and run in a
few microseconds; without it the same numpy source runs as is. ``NUMBA_DISABLE_JIT=1``
(numba's own switch) runs the Python source with numba installed.
"""

from __future__ import annotations

import os
from typing import Callable

try:
    import numba
except ImportError:  # the optional extra is not installed
    numba = None

__all__ = ["kernel", "COMPILED", "uncached_kernels"]

#: whether :func:`kernel` compiles (numba installed and not disabled)
COMPILED = numba is not None and not numba.config.DISABLE_JIT
_KERNELS: list = []  # the compiled kernels of the modules imported so far


def kernel(fn: Callable) -> Callable:
    """``fn`` compiled in nopython mode and cached on disk when numba is available,
    else ``fn`` itself: its body must be numpy that numba also compiles.

    A kernel may call other kernels of its own module only: numba's disk cache is
    invalidated when the kernel's source file changes, not when a kernel it inlined
    from another file does."""
    if not COMPILED:
        return fn
    compiled = numba.njit(cache=True, nogil=True)(fn)
    _KERNELS.append(compiled)
    return compiled


def uncached_kernels() -> int:
    """How many kernels of the modules imported so far have no compiled copy in
    numba's disk cache yet: their first call compiles them (some 30-45 s for the
    end-effector loop's, once per installation). 0 without numba."""
    n = 0
    for compiled in _KERNELS:
        try:  # numba's cache index of the kernel (numba 0.5x-0.6x)
            index = compiled._cache._cache_file._index_path
        except AttributeError:
            continue
        n += not os.path.exists(index)
    return n
