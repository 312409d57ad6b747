"""Tuning of the curvature LQR's input weight by closed-loop runs (section 4.2).

The paper tunes the LQR's input weight "to obtain similar maximum mover position
corrections as with the proportional curvature controller". The corrections depend on
the whole loop (drives, filters, the plant's model error), so the match is found by
simulation: :func:`match_lqr_corrections` runs the P controller once and solves for the
LQR aggressiveness (which sets R, see
:func:`~lambda_exu.controllers.curvature.curvature_schedule`) whose largest correction
equals it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.optimize import brentq
from tqdm import tqdm

from ..exceptions import ParameterError
from ..models.parameters import ManipulatorParameters
from .closed_loop import run_closed_loop
from .settings import PCC

__all__ = ["LqrMatch", "match_lqr_corrections", "BOUNDS"]

#: aggressiveness range searched [-]
BOUNDS = (0.05, 20.0)


@dataclass(frozen=True)
class LqrMatch:
    """LQR setting whose largest mover correction matches the P controller's.

    Attributes
    ----------
    aggressiveness : float
        Pass to ``run_closed_loop(..., curvature="lqr", aggressiveness=...)``.
    R : float
        The LQR input weight it gives.
    x_max : (float, float)
        Bryson's scales of the LQR on that run (the feedforward's first-mode maxima).
    correction_p, correction_lqr : float
        Largest correction over both movers [m].
    runs : int
        Closed-loop simulations spent on the search.
    """

    aggressiveness: float
    R: float
    x_max: tuple[float, float]
    correction_p: float
    correction_lqr: float
    runs: int


def match_lqr_corrections(params: ManipulatorParameters | None = None,
                          trajectory: str = "line-0.5", load: float | None = None,
                          Pcc: float = PCC, rtol: float = 0.01, progress: bool = False,
                          **sim) -> LqrMatch:
    """LQR aggressiveness whose largest mover correction equals the P controller's.

    The largest correction grows with the aggressiveness, so the root of
    log(max |s_cc|_LQR / max |s_cc|_P) is bracketed by doubling or halving from 1 and
    found with Brent's method in log(aggressiveness).

    Parameters
    ----------
    params : ManipulatorParameters, optional
        The model (default: the reference parameters).
    trajectory : str
        Trajectory of the runs the match is made on (case 1).
    load : float, optional
        Extra load of those runs [kg]; default ``params.extra_load.mass`` (the
        paper's section 4.2 load).
    Pcc : float
        P gain whose largest correction the LQR matches [m^2/s].
    rtol : float
        Relative tolerance on the aggressiveness.
    progress : bool
        Count the runs on a progress bar.
    **sim
        Further keyword arguments of
        :func:`~lambda_exu.controllers.closed_loop.run_closed_loop` (e.g.
        ``feedforward``, ``plant``, settings such as ``high_pass``).

    Raises
    ------
    ValueError
        No aggressiveness in ``BOUNDS`` matches (the message gives the corrections at
        the bounds that were tried).
    """
    params = ManipulatorParameters() if params is None else params
    load = params.extra_load.mass if load is None else load
    # settings of the LQR alone (Bryson's scales) go to the LQR runs only
    lqr_only = {k: sim.pop(k) for k in ("x_max",) if sim.get(k) is not None}
    sim.pop("x_max", None)
    with tqdm(desc="LQR matched to P (runs)", disable=not progress) as bar:

        def largest(curvature: str, aggressiveness: float = 1.0):
            extra = ({"aggressiveness": aggressiveness, **lqr_only} if curvature == "lqr"
                     else {})
            run = run_closed_loop(case=1, trajectory=trajectory, load=load, params=params,
                                  curvature=curvature, Pcc=Pcc, **extra, **sim)
            bar.update()
            return max(run.metrics.max_correction), run.meta["lqr"]

        target = largest("p")[0]
        if not target > 0:
            raise ParameterError(f"the P controller makes no correction on {trajectory!r} "
                                 f"(load {load} kg): nothing to match")
        runs: dict[float, tuple[float, dict]] = {}  # log(a) -> (f, the LQR's R, x_max)

        def f(log_a: float) -> float:
            if log_a not in runs:
                correction, lqr = largest("lqr", math.exp(log_a))
                runs[log_a] = (math.log(correction / target), lqr)
            return runs[log_a][0]

        lo, hi = _bracket(f, target)
        if f(lo) == 0.0 or f(hi) == 0.0:
            log_a = lo if f(lo) == 0.0 else hi
        else:  # xtol in log(a) is a relative tolerance on a
            log_a = brentq(f, lo, hi, xtol=rtol)
        correction = target * math.exp(f(log_a))
    lqr = runs[log_a][1]
    # tqdm counts nothing when disabled: the runs are the P run and the LQR ones
    return LqrMatch(math.exp(log_a), lqr["R"], tuple(lqr["x_max"]), target, correction,
                    1 + len(runs))


def _bracket(f, target: float) -> tuple[float, float]:
    """[lo, hi] in log(aggressiveness), one octave wide, with f changing sign."""
    step = math.log(2.0)
    lo = hi = 0.0
    if f(0.0) > 0:
        while f(lo) > 0:
            lo -= step
            if lo < math.log(BOUNDS[0]):
                raise ParameterError(f"even aggressiveness {math.exp(lo + step):.3g} gives "
                                     f"corrections above the P controller's "
                                     f"{target * 1e3:.3g} mm (range {BOUNDS})")
        return lo, lo + step
    while f(hi) < 0:
        hi += step
        if hi > math.log(BOUNDS[1]):
            raise ParameterError(f"even aggressiveness {math.exp(hi - step):.3g} gives "
                                 f"corrections below the P controller's "
                                 f"{target * 1e3:.3g} mm (range {BOUNDS})")
    return hi - step, hi
