"""Time integration of an assembled model and its recorded signals.

Only implicit integrators handle the constraints; generalized-alpha with index-3
constraints is used throughout (``TrapezoidalIndex2`` would need velocity-level
constraint offsets).
"""

from __future__ import annotations

import contextlib
import os
import threading
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Iterator

from ..exceptions import ParameterError
from ..exudyn_module import exu  # first: it chooses the compiled module  # isort: skip
import numpy as np

from ..storage import load_npz, save_npz_atomic, versions
from .assembly import Model

__all__ = ["DEFAULT_STEP", "DEFAULT_SPECTRAL_RADIUS", "DEFAULT_NEWTON_TOLERANCE",
           "DEFAULT_LINEAR_SOLVER", "LINEAR_SOLVERS", "SimulationResult",
           "SolverStatistics", "collect", "integrate", "run_meta", "solver_settings"]

#: default step size [s]; chosen from benchmarks/bench_model.py (README, performance)
DEFAULT_STEP = 1e-3
#: generalized-alpha spectral radius at infinity (light numerical damping of the
#: discretisation-dependent high modes)
DEFAULT_SPECTRAL_RADIUS = 0.8
#: Newton's relative tolerance. 1e-4 would save 0.9 of 2.2 iterations per step (about
#: 6 % of a closed-loop run) and moves E by 0.04 um without encoder quantisation, but
#: with it any change beyond round-off flips encoder counts and moves E by 1-2 um
#: (1.4 um on the line-0.5 reference with 1e-4, 2.2 um with 1e-6), more than the
#: 1 um the reference solutions are kept to; 1e-8 keeps them to 1e-13 m
#: (benchmarks/bench_step.py --ablation)
DEFAULT_NEWTON_TOLERANCE = 1e-8
#: linear solvers by name: on the ~30 unknowns of the closed loop Eigen's dense LU is
#: 1.26x faster than its sparse one (the default before) and 1.08x faster than
#: Exudyn's own dense LU (benchmarks/bench_step.py --ablation)
LINEAR_SOLVERS = {"dense": "EigenDense", "exudyn-dense": "EXUdense", "sparse": "EigenSparse"}
DEFAULT_LINEAR_SOLVER = "dense"


def solver_settings(t_end: float, step: float = DEFAULT_STEP,
                    spectral_radius: float = DEFAULT_SPECTRAL_RADIUS,
                    t_start: float = 0.0, *,
                    newton_tolerance: float = DEFAULT_NEWTON_TOLERANCE,
                    linear_solver: str = DEFAULT_LINEAR_SOLVER) -> exu.SimulationSettings:
    """Generalized-alpha settings used by all simulations of the toolkit.

    Parameters
    ----------
    t_end, t_start : float
        Time span [s].
    step : float
        Step size [s].
    spectral_radius : float
        Generalized-alpha spectral radius at infinity [-].
    newton_tolerance : float
        Newton's relative tolerance [-] (0 < tol < 1).
    linear_solver : {"dense", "exudyn-dense", "sparse"}
        Eigen's dense LU (default), Exudyn's dense LU or Eigen's sparse LU.
    """
    if not step > 0:
        raise ParameterError(f"step = {step!r} s must be > 0")
    if not t_end > t_start:
        raise ParameterError(f"t_end = {t_end!r} s must be greater than t_start = "
                             f"{t_start} s")
    if not 0.0 < newton_tolerance < 1.0:
        raise ParameterError(f"newton_tolerance = {newton_tolerance!r}; allowed: "
                             "0 < tol < 1")
    if linear_solver not in LINEAR_SOLVERS:
        raise ParameterError(f"linear_solver = {linear_solver!r}; allowed: "
                             + ", ".join(repr(k) for k in LINEAR_SOLVERS))
    ss = exu.SimulationSettings()
    ti = ss.timeIntegration
    ti.startTime = t_start
    ti.endTime = t_end
    ti.numberOfSteps = int(round((t_end - t_start) / step))
    ti.generalizedAlpha.spectralRadius = spectral_radius
    ti.newton.useModifiedNewton = True
    # the loop geometry changes along a motion: one Jacobian per step halves the
    # Newton iterations of a stale one (benchmarks/bench_model.py)
    ti.newton.modifiedNewtonJacUpdatePerStep = True
    ti.newton.relativeTolerance = newton_tolerance
    ti.verboseMode = 0
    ss.solution.file.write = False
    ss.solution.sensors.writePeriod = step
    ss.show.computationTime = False
    ss.show.statistics = False
    ss.linearSolver.solverType = getattr(exu.LinearSolverType, LINEAR_SOLVERS[linear_solver])
    return ss


@dataclass(frozen=True)
class SolverStatistics:
    """Work of one integration, from Exudyn's solver counters and timers.

    Attributes
    ----------
    steps : int
        Time steps taken (including halved ones).
    newton_iterations : int
        Newton iterations over all steps.
    jacobians : int
        Jacobian computations and factorisations.
    total_time : float
        Solver wall time [s] (Exudyn 1.13.6 fills only this one of its timers; the
        Python share is measured by benchmarks/bench_step.py).
    """

    steps: int
    newton_iterations: int
    jacobians: int
    total_time: float

    @property
    def iterations_per_step(self) -> float:
        return self.newton_iterations / max(self.steps, 1)

    @property
    def jacobians_per_step(self) -> float:
        return self.jacobians / max(self.steps, 1)

    @classmethod
    def of(cls, solver) -> "SolverStatistics":
        """Read the statistics of an Exudyn ``MainSolverImplicitSecondOrder``."""
        it = solver.it
        return cls(int(it.currentStepIndex), int(it.newtonStepsCount),
                   int(it.newtonJacobiCount), float(solver.timer.total))


@dataclass
class SimulationResult:
    """Signals of one simulation, sampled at every step.

    Attributes
    ----------
    t : ndarray, shape (n,)
        Time [s].
    E, J, marker1, marker2 : ndarray, shape (n, 2)
        Positions [m].
    J_short : ndarray, shape (n, 2)
        J as seen by the short link (loop closure check) [m].
    s, v : ndarray, shape (n, 2)
        Mover positions [m] and velocities [m/s].
    F : ndarray, shape (n, 2)
        Mover forces along s1, s2 [N] (constraint forces in position actuation).
    q_modal : ndarray, shape (n, n_modes)
        Elastic coordinates.
    kappa : ndarray, shape (n,)
        Gauge curvature [1/m].
    meta : dict
        Parameters and versions of the run.
    solver : SolverStatistics or None
        Steps, Newton iterations, Jacobians and times of the integration (None for a
        result read from a file).
    """

    t: np.ndarray
    E: np.ndarray
    J: np.ndarray
    J_short: np.ndarray
    marker1: np.ndarray
    marker2: np.ndarray
    s: np.ndarray
    v: np.ndarray
    F: np.ndarray
    q_modal: np.ndarray
    kappa: np.ndarray
    meta: dict = field(default_factory=dict)
    solver: SolverStatistics | None = None

    def save(self, path: str | os.PathLike) -> Path:
        """Write an ``.npz`` atomically (temporary file, then rename) with ``meta`` as
        JSON inside.

        Parameters
        ----------
        path : path
            File to write.
        """
        arrays = {k: v for k, v in self.__dict__.items() if isinstance(v, np.ndarray)}
        return save_npz_atomic(path, arrays, self.meta)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SimulationResult":
        """Inverse of :meth:`save`.

        Parameters
        ----------
        path : path
            File written by :meth:`save`.
        """
        arrays, meta = load_npz(path)
        names = {f.name for f in fields(cls)}
        if not names >= set(arrays) or not names - {"meta", "solver"} <= set(arrays):
            # a closed-loop run's file raised "unexpected keyword argument 'E_desired'"
            what = ("a closed-loop run's file: lambda_exu.Run.load reads its folder"
                    if "E_desired" in arrays else f"not a SimulationResult's file (arrays "
                    f"{sorted(arrays)})")
            raise ParameterError(f"{str(path)!r} is {what}")
        return cls(meta=meta, **arrays)

    def plot(self, path: str | os.PathLike, E_desired: np.ndarray | None = None) -> Path:
        """E, mover positions and curvature over time (PNG).

        Parameters
        ----------
        path : path
            PNG file to write.
        E_desired : ndarray, shape (n, 2), optional
            Desired E on the same time grid, drawn for comparison [m].
        """
        from ..plotting import plot_motion_response

        return plot_motion_response(self, path, E_desired)


def run_meta(model: Model, **extra) -> dict:
    """Parameters and versions recorded beside every result."""
    return {"versions": versions(), "params": model.params.to_dict(),
            "flexible": model.reduced is not None, "load_mass": model.load_mass,
            "stiffness_damping": model.stiffness_damping, **extra}


def integrate(model: Model, t_end: float, step: float = DEFAULT_STEP,
              spectral_radius: float = DEFAULT_SPECTRAL_RADIUS,
              t_start: float = 0.0, *,
              newton_tolerance: float = DEFAULT_NEWTON_TOLERANCE,
              linear_solver: str = DEFAULT_LINEAR_SOLVER) -> SimulationResult:
    """Integrate ``model`` from its initial state and collect the sensor signals.

    This is the plain time integration of a built model (prescribed motion, forces or
    a controller callback given to :func:`~lambda_exu.models.assembly.build_model`);
    :func:`~lambda_exu.controllers.closed_loop.run_closed_loop` is the closed-loop run
    of a Table 1 case. The result carries the solver's statistics (``result.solver``).

    Parameters
    ----------
    model : Model
        From :func:`~lambda_exu.models.assembly.build_model`.
    t_end : float
        End time [s].
    step : float
        Integration step [s].
    spectral_radius : float
        Generalized-alpha spectral radius at infinity, in [0, 1].
    t_start : float
        Start time [s].
    newton_tolerance : float
        Newton's relative tolerance [-] (0 < tol < 1).
    linear_solver : {"dense", "exudyn-dense", "sparse"}
        Linear solver of the Newton iteration (:func:`solver_settings`).

    Raises
    ------
    RuntimeError
        If Exudyn's solver does not converge.
    KeyboardInterrupt
        Ctrl-C during the integration, also from inside a user function (which
        Exudyn passes on as its ModelError or pybind11's SystemError, depending on
        the compiled module and where the signal lands).

    Notes
    -----
    Exudyn's console output is off while it integrates (``exudyn.config.
    printToConsole``, also for ``exudyn.Print`` in a user's callback): it printed a
    failure banner on stdout, into ``--json`` output, for failures raised here with
    their reason anyway.
    """
    ss = solver_settings(t_end, step, spectral_radius, t_start,
                         newton_tolerance=newton_tolerance, linear_solver=linear_solver)
    with _quiet_console():
        try:
            ok, reason = model.mbs.SolveDynamic(ss), ""
        except Exception as err:
            # Ctrl-C inside a user function reaches here wrapped in Exudyn's ModelError
            # or a SystemError of pybind11: an interrupt, not a model or solver failure
            if _interrupted(err):
                raise KeyboardInterrupt from None
            if not isinstance(err, exu.SolverError):
                raise
            ok, reason = False, str(err)
    if ok is False:
        raise RuntimeError(f"time integration did not converge (step {step} s, "
                           f"t_end {t_end} s) {reason}".strip())
    res = collect(model, meta=run_meta(model, step=step, t_end=t_end))
    res.solver = SolverStatistics.of(model.mbs.sys["dynamicSolver"])
    return res


#: integrations running in this process (threads of one Dask worker, say) and the
#: console setting before the first: Exudyn's switch is one for the process
_CONSOLE = {"running": 0, "before": True}
_CONSOLE_LOCK = threading.Lock()


@contextlib.contextmanager
def _quiet_console() -> Iterator[None]:
    """Exudyn's console output off (its failure banner went to stdout) until the last
    integration running in this process ends, then as it was."""
    with _CONSOLE_LOCK:
        if not _CONSOLE["running"]:
            _CONSOLE["before"] = exu.config.printToConsole
            exu.config.printToConsole = False
        _CONSOLE["running"] += 1
    try:
        yield
    finally:
        with _CONSOLE_LOCK:
            _CONSOLE["running"] -= 1
            if not _CONSOLE["running"]:
                exu.config.printToConsole = _CONSOLE["before"]


def _interrupted(err: BaseException) -> bool:
    """Whether ``err`` is, or was raised from, a KeyboardInterrupt (its explicit causes
    only: a failure raised while an interrupt was being handled is that failure)."""
    seen = set()
    while err is not None and id(err) not in seen:
        if isinstance(err, KeyboardInterrupt):
            return True
        seen.add(id(err))
        err = err.__cause__
    return False


def collect(model: Model, meta: dict | None = None) -> SimulationResult:
    """Read the stored sensor data of ``model`` into a :class:`SimulationResult`."""
    get = model.mbs.GetSensorStoredData
    sens = model.sensors
    E = get(sens["E"])
    t = E[:, 0]
    pos = {k: get(sens[k])[:, 1:3] for k in ("E", "J", "J_short", "marker1", "marker2")}
    x1, x2 = get(sens["mover1"])[:, 1], get(sens["mover2"])[:, 1]
    v1, v2 = get(sens["mover1_t"])[:, 1], get(sens["mover2_t"])[:, 1]
    s = np.column_stack([-x1, x2])
    v = np.column_stack([-v1, v2])
    f1, f2 = get(sens["force1"])[:, 1], get(sens["force2"])[:, 1]
    # drive coordinates are x1 = -s1, x2 = s2; the constraint force comes with the
    # opposite sign convention from an applied load
    sign = 1.0 if model.actuation == "position" else -1.0
    F = sign * np.column_stack([f1, -f2])
    if "modal" in sens:
        q = get(sens["modal"])[:, 1:]
    else:
        q = np.zeros((t.size, 0))
    return SimulationResult(t, pos["E"], pos["J"], pos["J_short"], pos["marker1"],
                            pos["marker2"], s, v, F, q, model.curvature(q)
                            if q.shape[1] else np.zeros(t.size), meta or {})
