"""Evaluate an assembled Exudyn model's equations at given states, without integrating.

Used for energy checks, for the inversion and for anything that needs M(q), the
generalised forces f(q, q') or the constraint Jacobian at arbitrary states.
"""

from __future__ import annotations

from ..exudyn_module import exu  # first: it chooses the compiled module  # isort: skip
import numpy as np

from .assembly import Model

__all__ = ["SystemEvaluator"]


class SystemEvaluator:
    """Mass matrix and ODE2 right-hand side of a model at given states.

    Parameters
    ----------
    model : Model
        Assembled model; its state is overwritten by the evaluations.
    """

    def __init__(self, model: Model) -> None:
        self.model = model
        self._solver = exu.MainSolverImplicitSecondOrder()
        ss = exu.SimulationSettings()
        ss.linearSolver.solverType = exu.LinearSolverType.EXUdense
        ss.solution.file.write = False  # InitializeSolver would open a solution file
        self._solver.InitializeSolver(model.mbs, ss)
        self.n = self._solver.GetODE2size()
        sd = model.mbs.systemData
        self._modal_idx = None if model.modal_node is None else \
            np.asarray(sd.GetNodeLTGODE2(model.modal_node))

    def _set(self, q: np.ndarray, qt: np.ndarray | None) -> None:
        sd = self.model.mbs.systemData
        cfg = exu.ConfigurationType.Current
        sd.SetODE2Coordinates(np.asarray(q, dtype=float), configuration=cfg)
        if qt is not None:
            sd.SetODE2Coordinates_t(np.asarray(qt, dtype=float), configuration=cfg)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """System mass matrix M(q) (n x n)."""
        self._set(q, None)
        self._solver.ComputeMassMatrix(self.model.mbs)
        return np.array(self._solver.GetSystemMassMatrix())

    def rhs(self, q: np.ndarray, qt: np.ndarray) -> np.ndarray:
        """ODE2 right-hand side f(q, q') (forces incl. quadratic velocity terms)."""
        self._set(q, qt)
        self._solver.ComputeODE2RHS(self.model.mbs)
        return np.array(self._solver.GetSystemResidual())[:self.n]

    def mechanical_energy(self, q: np.ndarray, qt: np.ndarray) -> float:
        """Kinetic plus elastic strain energy [J] (plane of motion has no gravity)."""
        T = 0.5 * qt @ self.mass_matrix(q) @ qt
        if self._modal_idx is None:
            return float(T)
        qm = np.asarray(q)[self._modal_idx]
        _, K = self.model.reduced.reduced_matrices()
        return float(T + 0.5 * qm @ K @ qm)
