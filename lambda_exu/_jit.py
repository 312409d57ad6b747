"""Optional compilation of the per-sample kernels of the online loops.

The estimator and the end-effector controller run their linear algebra once per
controller sample inside Exudyn's integration; in numpy most of that time is call
overhead on 21 x 21 matrices. With numba installed (``pip install lambda-exu[fast]``)
the kernels below are compiled once (cached on disk beside the sources) and run in a
few microseconds; without it the same numpy source runs as is. ``NUMBA_DISABLE_JIT=1``
(numba's own switch) runs the Python source with numba installed.
"""

from __future__ import annotations

import contextlib
from typing import Callable, Iterator

try:
    import numba
except ImportError:  # the optional extra is not installed
    numba = None

__all__ = ["kernel", "COMPILED", "compile_notice"]

#: whether :func:`kernel` compiles (numba installed and not disabled)
COMPILED = numba is not None and not numba.config.DISABLE_JIT


def kernel(fn: Callable) -> Callable:
    """``fn`` compiled in nopython mode and cached on disk when numba is available,
    else ``fn`` itself: its body must be numpy that numba also compiles.

    A kernel may call other kernels of its own module only: numba's disk cache is
    invalidated when the kernel's source file changes, not when a kernel it inlined
    from another file does."""
    if not COMPILED:
        return fn
    return numba.njit(cache=True, nogil=True)(fn)


@contextlib.contextmanager
def compile_notice(say: Callable[[], None]) -> Iterator[None]:
    """Within the block, call ``say()`` once when numba first compiles a kernel (some
    30-45 s for the end-effector loop's, once per installation); a kernel loaded from
    numba's disk cache calls nothing. Numba's compile event fires on a cache miss
    only, for exactly the signatures a run needs. Workers forked inside the block
    inherit the listener and say it once each when they compile (a sweep's workers
    compile in parallel, the parent nothing; spawned and Dask workers say nothing).
    Without numba a no-op."""
    if not COMPILED:
        yield
        return
    from numba.core import event

    class _Once(event.Listener):
        said = False

        def on_start(self, ev: event.Event) -> None:
            if not self.said:
                self.said = True
                say()

        def on_end(self, ev: event.Event) -> None:
            pass

    with event.install_listener("numba:compile", _Once()):
        yield
