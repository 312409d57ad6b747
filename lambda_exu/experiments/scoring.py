"""Scoring as the paper reports it: e_rms and e_max of E, each figure the mean of
three runs with different measurement-noise seeds."""

from __future__ import annotations

import numpy as np

from ..exceptions import ParameterError
from ..controllers.closed_loop import Run, run_closed_loop

__all__ = ['DEFAULT_SEEDS', 'score', 'scored_runs']

#: runs per reported figure (paper: "each bar represents the average of three
#: measurements")
DEFAULT_SEEDS = (0, 1, 2)
_KEYS = ("e_rms", "e_max", "end_overshoot", "ideal_e_rms", "ideal_e_max", "mover_e_rms",
         "mover_e_max", "peak_current")


def score(runs: list[Run]) -> dict:
    """Mean, standard deviation, min and max over runs of each metric: the measured
    and ideal e_rms and e_max, the end overshoot, the movers' errors and the peak
    currents (SI units), with ``n`` and the runs' ``seeds``.

    Parameters
    ----------
    runs : list of Run
        Runs of one configuration (usually one per seed).

    Raises
    ------
    ValueError
        For an empty list.
    """
    if not runs:
        raise ParameterError("score() needs at least one run, got an empty list")
    out = {"n": len(runs), "seeds": [r.settings.seed for r in runs]}
    for k in _KEYS:
        x = np.array([getattr(r.metrics, k) for r in runs], dtype=float)
        out[k] = {"mean": x.mean(axis=0).tolist(), "std": x.std(axis=0).tolist(),
                  "min": x.min(axis=0).tolist(), "max": x.max(axis=0).tolist()}
    return out


def scored_runs(case, trajectory, seeds=DEFAULT_SEEDS, measure: str = "camera",
                **kw) -> tuple[dict, list[Run]]:
    """Run a case once per seed and score the runs."""
    runs = [run_closed_loop(case=case, trajectory=trajectory, measure=measure, seed=s,
                            **kw) for s in seeds]
    return score(runs), runs
