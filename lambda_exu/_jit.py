"""Optional compilation of the per-sample kernels of the online loops.

The estimator and the end-effector controller run their linear algebra once per
controller sample inside Exudyn's integration; in numpy most of that time is call
overhead on 21 x 21 matrices. With numba installed (``pip install lambda-exu[fast]``)
the kernels below are compiled once (cached on disk beside the sources) and run in a
few microseconds; without it the same numpy source runs as is. ``NUMBA_DISABLE_JIT=1``
(numba's own switch) runs the Python source with numba installed.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.linalg.lapack import dposv

try:
    import numba
except ImportError:  # the optional extra is not installed
    numba = None

__all__ = ["kernel", "spd_solve", "COMPILED"]

#: whether :func:`kernel` compiles (numba installed and not disabled)
COMPILED = numba is not None and not numba.config.DISABLE_JIT


def kernel(fn: Callable) -> Callable:
    """``fn`` compiled in nopython mode and cached on disk when numba is available,
    else ``fn`` itself: its body must be numpy that numba also compiles."""
    if not COMPILED:
        return fn
    return numba.njit(cache=True, nogil=True)(fn)


def _spd_solve_lapack(S: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    _, sol, info = dposv(S, rhs)
    if info:
        raise np.linalg.LinAlgError(f"matrix not positive definite (LAPACK info {info})")
    return sol


def _spd_solve_numpy(S: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    np.linalg.cholesky(S)  # raises LinAlgError unless S is positive definite
    return np.linalg.solve(S, rhs)


#: X with S X = rhs for a symmetric positive definite S (LinAlgError otherwise):
#: compiled, numpy's Cholesky check and solve; in Python, LAPACK's dposv directly
#: (numpy's wrappers cost 12 us on a 3 x 3 system, five times the solve)
spd_solve = kernel(_spd_solve_numpy) if COMPILED else _spd_solve_lapack
