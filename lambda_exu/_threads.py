"""One BLAS thread for the inversions, whose round-off a run's numbers depend on.

OpenBLAS splits a product differently with another thread count, which changes the
last bit of a result: the elastic feedforward's currents by 2e-16 between one and two
threads, which the rails' stick-slip grows to 0.2 mm of E in a loaded run with
end-effector feedback. A feedforward cached by a process with two threads and one
computed by a sweep worker with one would then make the same run differ. One thread
costs the inversion nothing measurable (line-0.5: 0.91 against 0.93 s). A closed-loop
run itself gives the same bits with one or two threads (its matrices are too small for
OpenBLAS to split), so it is not limited. The limit is process-wide: two inversions in
threads of one process would restore each other's limit (the sweep's workers run one
case at a time under a limit of one).
"""

from __future__ import annotations

import functools
from typing import Callable, TypeVar

from threadpoolctl import threadpool_limits

__all__ = ["one_blas_thread"]

F = TypeVar("F", bound=Callable)


def one_blas_thread(fn: F) -> F:
    """``fn`` run with the BLAS libraries limited to one thread (about 1.4 ms a call
    to set and restore the limits: for whole runs and inversions, not per sample)."""

    @functools.wraps(fn)
    def limited(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return limited  # type: ignore[return-value]
