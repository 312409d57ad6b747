"""Closed-loop run: feedforward + cascade drive control inside Exudyn's integration.

The two drive controllers run in a pre-step user function (sampled with zero-order hold
at the controller sample time = the integration step); the rail friction of the plant
is a connector inside the implicit integrator.

A run takes two parameter sets: the *model* (``params``), on which the feedforward, the
gain schedule, the friction compensation and the curvature design are computed, and the
*plant* (``plant``), which Exudyn simulates. They are the same unless a plant is given;
both, and their difference, are recorded in the run's metadata.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..exceptions import ControlError, FeedforwardMismatch, MeasurementError, ParameterError
from ..inversion.cache import cached_feedforward
from ..inversion.feedforward import Feedforward
from ..inversion.trajectories import REFERENCE_LINE, Trajectory, get_trajectory
from ..models.assembly import build_model
from ..models.friction import stribeck_scalar
from ..models.parameters import Accelerometer, Drive, ManipulatorParameters
from ..models.sensors import (AccelerometerSensor, StrainGaugeBridge, calibrate_camera,
                              camera_measurement)
from ..models.simulation import SimulationResult, integrate
from ..storage import save_npz_atomic, to_json, versions, write_text_atomic
from .cascade import CascadeGains, DriveController
from .cases import ControlCase, get_case
from ..estimation.filter import EstimateLog, EstimatorSettings
from .curvature import CurvatureController, design_mode, has_curvature, state_maxima
from .ee_feedback import REST_SPEED, EEFeedbackController, EEFeedbackDesign
from .scheduling import GainTable, gain_schedule
from .settings import RunSettings

__all__ = ["run_closed_loop", "Run", "RunMetrics", "CascadePair", "ControlError",
           "LOOP_DESIGNS", "MODEL_ONLY_FIELDS", "check_feedforward", "check_loop_designs",
           "check_plant", "check_run", "check_run_folder",
           "camera_error", "camera_tail", "error_metrics", "tracking_window",
           "gauge_bridge"]

#: the files of :meth:`Run.save` besides the PNGs of :meth:`Run.plot`
RUN_FILES = ("run.npz", "run.json", "feedforward.npz")
#: a mover error beyond this is an unstable or hopeless control loop [m]
UNSTABLE_ERROR = 0.05
#: a run warns when a drive's current sat at a limit (the controller's or the plant
#: amplifier's) for this long [s]: no Table 1 run, loaded or not, saturates in a single
#: sample, and a share of the run would be diluted by its rests (50 ms of a 3 s run
#: set e_max 6.95 mm against 0.03)
SATURATION_TIME = 0.01
#: the evaluation window ends this long after the motion [s] (docs/parameters.md)
EVALUATION_TAIL = 0.5
#: residual vibration has settled once |kappa - kappa_rest| stays below this share of
#: the peak curvature during the motion
SETTLE_FRACTION = 0.1
#: ... and stays there over the run's last SETTLE_HOLD [s] (longer than a period of the
#: first mode, 0.35 s with the 0.4 kg load); otherwise the run ends unsettled
SETTLE_HOLD = 0.5
#: end-effector corrections faster than this get the drives' friction compensation
#: too [m/s] (below, the compensation's +-13.5 N chattered on the estimate's noise:
#: 45 % more Newton iterations than at 2 mm/s, for no better accuracy); the same
#: speed below which the EE loop counts the movers as at rest
CORRECTION_FRICTION_RATE = REST_SPEED


def tracking_window(traj: Trajectory) -> tuple[float, float]:
    """Evaluation window [t0, t0 + T + 0.5 s] of e_rms and e_max."""
    t0, t1 = traj.window
    return t0, t1 + EVALUATION_TAIL


def error_metrics(t: np.ndarray, e: np.ndarray, window: tuple[float, float]) -> dict:
    """rms and max of an error signal (..., k) over ``window``."""
    m = (t >= window[0]) & (t <= window[1])
    if not m.any():
        raise ParameterError(f"evaluation window {window} s holds no samples")
    if not np.all(np.isfinite(e[m])):
        raise MeasurementError(f"error signal has NaN samples inside the window {window} s")
    ew = e[m]
    return {"rms": np.sqrt(np.mean(ew**2, axis=0)).tolist(),
            "max": np.abs(ew).max(axis=0).tolist()}


def estimation_metrics(est: EstimateLog, t: np.ndarray, E: np.ndarray,
                       motion: tuple[float, float]) -> dict:
    """Estimation error |E_est - E| during the motion (rms, max) [m] and the mean
    normalised errors over the motion: NEES of E (2 if consistent) and NIS of the
    innovations (about 0.6 in a consistent run, :class:`EstimateLog`), and the load
    mass estimated at the end [kg].

    Parameters
    ----------
    est : EstimateLog
        The estimator's outputs.
    t : ndarray
        Time of the plant's signals [s].
    E : ndarray, shape (n, 2)
        The plant's true E [m].
    motion : (float, float)
        The motion window [s].
    """
    m = (est.t >= motion[0]) & (est.t <= motion[1])
    err = est.error(t, E)[m]
    return {"estimate_e_rms": float(np.sqrt(np.mean(err**2))),
            "estimate_e_max": float(err.max()),
            "estimate_nees": float(est.nees(t, E)[m].mean()),
            "estimate_nis": float(est.nis[m].mean()),
            "estimate_mass_end": float(est.mass[-1])}


def _metric(unit: str, doc: str, default: Any = dataclasses.MISSING) -> Any:
    return field(default=default, metadata={"unit": unit, "doc": doc})


@dataclass(frozen=True)
class RunMetrics:
    """Scores of a closed-loop run; every value in SI units (the ``unit`` of each
    field's metadata, also listed here).

    Attributes
    ----------
    e_rms, e_max : float
        rms and largest |E - E_desired| over the evaluation window, as measured
        (``measure`` setting) [m].
    end_overshoot : float
        Largest |E - E_desired| in the 0.5 s after the motion, as measured [m].
    ideal_e_rms, ideal_e_max : float
        The same as ``e_rms`` and ``e_max`` from the exact E [m].
    mover_e_rms, mover_e_max : (float, float)
        rms and largest mover error against the feedforward, movers 1 and 2 [m].
    peak_current : (float, float)
        Largest current command [A].
    saturated_steps : (int, int)
        Controller samples with the current at its limit [-].
    window : (float, float)
        Evaluation window [s].
    curvature_settling_time : float
        Time after the motion until |kappa - kappa_rest| stays within 10 % of the peak
        curvature [s]; a lower bound where ``curvature_settled`` is False.
    curvature_settled : bool
        Whether the curvature stayed in that band over the run's last 0.5 s.
    kappa_max : float
        Largest |gauge curvature| [1/m].
    max_correction : (float, float)
        Largest curvature-controller correction of each mover reference [m].
    clipped_corrections : (int, int)
        Samples at which a correction was clipped at the stroke [-].
    estimate_e_rms, estimate_e_max : float or None
        rms and largest |E_est - E| of the online estimator during the motion [m]
        (None without an estimator, ``feedback`` "off").
    estimate_nees, estimate_nis : float or None
        Mean normalised estimation error of E (2 if the covariance is consistent) and
        mean normalised innovation squared over the motion (about 0.6 in a consistent
        run, 1.5 with the accelerometer: the encoders' noise model is wider than
        their quantisation, :class:`~lambda_exu.estimation.EstimateLog`) [-]; the
        NEES is NaN if the covariance of E was not positive definite at a sample of
        the motion (:meth:`EstimateLog.nees`: no NEES there, not a number left out).
    estimate_mass_end : float or None
        Load mass the estimator found by the end of the run [kg].
    off_grid_samples : int
        Controller samples taken off the sample grid t0 + k h. Exudyn halves a step
        where Newton fails on the steep rail friction; the closed loop ends every step
        that would cross a sample time on it (``sample_grid`` of
        :func:`~lambda_exu.models.assembly.build_model`), so this is 0 unless a
        controller is driven outside :func:`run_closed_loop` [-].
    amplifier_clipped_steps : (int, int)
        Controller samples at which the plant's amplifier clipped the command at its
        current limit, one below the model's (``saturated_steps`` counts the
        controller's own clip; ``peak_current`` and ``Run.i`` are the commands) [-].
    """

    e_rms: float = _metric("m", "rms |E - E_d| over the window, as measured")
    e_max: float = _metric("m", "largest |E - E_d| over the window, as measured")
    end_overshoot: float = _metric("m", "largest |E - E_d| in the 0.5 s after the motion")
    ideal_e_rms: float = _metric("m", "rms |E - E_d| of the exact E")
    ideal_e_max: float = _metric("m", "largest |E - E_d| of the exact E")
    mover_e_rms: tuple[float, float] = _metric("m", "rms mover error, movers 1 and 2")
    mover_e_max: tuple[float, float] = _metric("m", "largest mover error")
    peak_current: tuple[float, float] = _metric("A", "largest current command")
    saturated_steps: tuple[int, int] = _metric("-", "samples at the current limit")
    window: tuple[float, float] = _metric("s", "evaluation window")
    curvature_settling_time: float = _metric("s", "residual-vibration settling time")
    curvature_settled: bool = _metric("-", "settled before the run ended")
    kappa_max: float = _metric("1/m", "largest |gauge curvature|")
    max_correction: tuple[float, float] = _metric("m", "largest curvature correction")
    clipped_corrections: tuple[int, int] = _metric("-", "corrections clipped at the stroke")
    off_grid_samples: int = _metric("-", "controller samples off the sample grid")
    estimate_e_rms: float | None = _metric("m", "rms |E_est - E| during the motion", None)
    estimate_e_max: float | None = _metric("m", "largest |E_est - E| during the motion",
                                           None)
    estimate_nees: float | None = _metric("-", "mean NEES of E over the motion", None)
    estimate_nis: float | None = _metric("-", "mean NIS over the motion", None)
    estimate_mass_end: float | None = _metric("kg", "estimated load at the end", None)
    amplifier_clipped_steps: tuple[int, int] = _metric(
        "-", "samples the plant's amplifier clipped below the command", (0, 0))

    @staticmethod
    def units() -> dict[str, str]:
        """Unit of every field."""
        return {f.name: f.metadata["unit"] for f in dataclasses.fields(RunMetrics)}

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (pairs as lists), SI units."""
        return {k: list(v) if isinstance(v, tuple) else v
                for k, v in dataclasses.asdict(self).items()}

    def flat(self) -> dict[str, float]:
        """Scalar columns for tables: a pair ``x`` becomes ``x_1``, ``x_2``."""
        out: dict[str, float] = {}
        for k, v in dataclasses.asdict(self).items():
            if isinstance(v, tuple):
                out[f"{k}_1"], out[f"{k}_2"] = v
            else:
                out[k] = v
        return out


@dataclass
class Run:
    """Result of one closed-loop simulation.

    Attributes
    ----------
    result : SimulationResult
        Raw signals of the plant.
    ff : Feedforward
        The feedforward the run followed (computed on the model).
    E_desired : ndarray, shape (n, 2)
        Desired end-effector position [m].
    e : ndarray, shape (n,)
        |E - E_desired| as measured [m] (NaN where the camera saw nothing).
    s_ff : ndarray, shape (n, 2)
        Mover references of the feedforward [m].
    i : ndarray, shape (n, 2)
        Current commands [A].
    metrics : RunMetrics
        Scores (SI units).
    settings : RunSettings
        What was run.
    meta : dict
        Settings, model and plant parameters and their difference, gains, versions;
        with the estimator its ``EstimatorSettings`` (``estimator``) and with EE
        feedback its ``EEFeedbackDesign`` (``ee_design``) as dicts.
    s_cc : ndarray, shape (n, 2)
        Corrections of the mover references by curvature control or end-effector
        feedback [m] (zeros without).
    estimate : EstimateLog or None
        Outputs of the online end-effector estimator (``feedback`` "ee" or "observe").
    """

    result: SimulationResult
    ff: Feedforward
    E_desired: np.ndarray
    e: np.ndarray
    s_ff: np.ndarray
    i: np.ndarray
    metrics: RunMetrics
    settings: RunSettings
    meta: dict = field(default_factory=dict)
    s_cc: np.ndarray | None = None
    estimate: EstimateLog | None = None

    def __repr__(self) -> str:
        # the dataclass's own repr printed every signal and the parameters three times
        st, m = self.settings, self.metrics
        case = st.case if isinstance(st.case, int) else f"custom {st.case.number}"
        traj = st.trajectory if isinstance(st.trajectory, str) else st.trajectory.name
        return (f"Run(case={case!r}, trajectory={traj!r}, load={st.load!r}, "
                f"measure={st.measure!r}, curvature={st.curvature!r}, "
                f"feedback={st.feedback!r}, seed={st.seed!r}; e_rms={m.e_rms:.4g} m, "
                f"e_max={m.e_max:.4g} m, end_overshoot={m.end_overshoot:.4g} m; "
                f"{self.t.size} samples over [{self.t[0]:g}, {self.t[-1]:g}] s)")

    @property
    def t(self) -> np.ndarray:
        """Time [s]."""
        return self.result.t

    @property
    def mover_error(self) -> np.ndarray:
        """Mover positions minus the feedforward's, shape (n, 2) [m]."""
        return self.result.s - self.s_ff

    def save(self, out_dir: str | os.PathLike, plots: bool = True) -> Path:
        """Write ``run.npz`` (atomic, meta inside), ``run.json``, the feedforward
        (``feedforward.npz``) and PNGs to a folder.

        Parameters
        ----------
        out_dir : path
            Folder, created if missing.
        plots : bool
            Also write the PNGs of :meth:`plot`.
        """
        out = check_run_folder(out_dir, "Run.save", f"{', '.join(RUN_FILES)}, PNGs")
        r = self.result
        arrays = {"t": r.t, "E": r.E, "E_desired": self.E_desired, "e": self.e,
                  "s": r.s, "s_ff": self.s_ff, "v": r.v, "i": self.i, "F": r.F,
                  "kappa": r.kappa, "q_modal": r.q_modal, "marker1": r.marker1,
                  "marker2": r.marker2, "J": r.J, "J_short": r.J_short}
        if self.s_cc is not None:
            arrays["s_cc"] = self.s_cc
        meta = dict(self.meta, metrics=self.metrics.to_dict(), simulation=r.meta)
        if self.estimate is not None:
            est = self.estimate
            arrays.update({"estimate_t": est.t, "E_est": est.E, "E_est_t": est.E_t,
                           "P_E": est.P_E, "q_e_est": est.q_e, "mass_est": est.mass,
                           "bias_est": est.bias, "nis": est.nis})
            meta["estimate_meta"] = est.meta
        save_npz_atomic(out / RUN_FILES[0], arrays, meta)
        write_text_atomic(out / RUN_FILES[1], to_json(meta, indent=2))
        # the one the run followed (its grid, friction compensation): the cache's for
        # the model need not be it
        self.ff.save(out / RUN_FILES[2])
        if plots:
            self.plot(out)
        return out

    @classmethod
    def load(cls, folder: str | os.PathLike, trajectory: Trajectory | None = None
             ) -> "Run":
        """A run written by :meth:`save` (or ``lambda-exu simulate --out``): its signals,
        metrics, settings, meta and feedforward as saved. ``result.solver`` is None: a
        file does not keep the solver's statistics.

        Parameters
        ----------
        folder : path
            The folder :meth:`save` wrote, or its ``run.npz``.
        trajectory : Trajectory or str, optional
            For a run on a trajectory of one's own (a file keeps its name, not its
            path function): that trajectory (checked: its name and desired E).

        Raises
        ------
        ParameterError
            A folder without a complete run, or one of a run this version cannot
            rebuild (a trajectory of one's own not given, a run saved before 0.8.4, a
            ``run.npz`` without its ``feedforward.npz`` whose feedforward the cache
            does not give).
        """
        from ..inversion.trajectories import TRAJECTORY_NAMES
        from ..storage import load_npz

        folder = Path(folder)
        if folder.name == RUN_FILES[0] and folder.is_file():
            folder = folder.parent
        path = folder / RUN_FILES[0]
        if not path.is_file():
            raise ParameterError(f"{str(folder)!r} holds no {RUN_FILES[0]}; allowed: a "
                                 "folder written by Run.save or simulate --out")
        a, meta = load_npz(path)
        missing = [k for k in ("J", "J_short") if k not in a] + [
            k for k in ("settings", "metrics", "params", "trajectory", "feedforward",
                        "step", "simulation") if k not in meta]
        if missing:
            raise ParameterError(f"{str(path)!r} lacks {missing}: saved before 0.8.4 "
                                 "(lambda_exu.storage.load_npz reads its arrays and meta)")
        name = meta["trajectory"]
        if isinstance(trajectory, str):
            trajectory = get_trajectory(trajectory)
        if trajectory is not None and not isinstance(trajectory, Trajectory):
            raise TypeError(f"trajectory must be a Trajectory or a reference name, not "
                            f"{type(trajectory).__name__}")
        if trajectory is not None:
            # the name, and the path: another line of the same name loaded silently
            off = (float(np.abs(trajectory.position(a["t"]) - a["E_desired"]).max())
                   if trajectory.name == name else math.inf)
            if not off <= PATH_TOLERANCE:
                raise ParameterError(
                    f"trajectory {trajectory.name!r} is not the one the run followed "
                    f"({name!r}" + ("" if off == math.inf else
                                   f", its desired E {off * 1e3:.3g} mm off") + ")")
        if trajectory is None and name not in TRAJECTORY_NAMES:  # a case of one's own
            # is kept whole, a path as its name only
            raise ParameterError(f"{str(folder)!r} is a run of a trajectory of its own "
                                 f"({name!r}); pass it: Run.load(folder, trajectory=...)")
        meta = dict(meta)
        metrics = RunMetrics(**{k: tuple(v) if isinstance(v, list) else v
                                for k, v in meta.pop("metrics").items()})
        settings = RunSettings.from_dict(
            meta["settings"] if trajectory is None else
            {**meta["settings"], "trajectory": trajectory})
        ff_path = folder / RUN_FILES[2]
        if ff_path.is_file():
            ff = Feedforward.load(ff_path)
            if (ff.trajectory, ff.model) != (meta["trajectory"], meta["feedforward"]):
                raise ParameterError(f"{str(ff_path)!r} is the {ff.model} feedforward of "
                                     f"{ff.trajectory!r}, but the run followed the "
                                     f"{meta['feedforward']} one of {meta['trajectory']!r}")
        else:
            # run.npz alone: the cache's for the model, if it is the one the run followed
            # (its references at the run's samples, bit for bit)
            ff = cached_feedforward(ManipulatorParameters.from_dict(meta["params"]),
                                    trajectory or name, meta["feedforward"], meta["step"])
            if not np.array_equal(_references(ff, a["t"]), a["s_ff"]):
                raise ParameterError(f"{str(folder)!r} lacks {RUN_FILES[2]}, and the "
                                     "cache's feedforward for the run's model is not the "
                                     "one it followed (another grid or friction)")
        result = SimulationResult(a["t"], a["E"], a["J"], a["J_short"], a["marker1"],
                                  a["marker2"], a["s"], a["v"], a["F"], a["q_modal"],
                                  a["kappa"], meta.pop("simulation"))
        estimate = None
        if "estimate_t" in a:
            estimate = EstimateLog(a["estimate_t"], a["E_est"], a["E_est_t"], a["P_E"],
                                   a["q_e_est"], a["mass_est"], a["bias_est"], a["nis"],
                                   meta.pop("estimate_meta"))
        return cls(result, ff, a["E_desired"], a["e"], a["s_ff"], a["i"], metrics,
                   settings, meta, a.get("s_cc"), estimate)

    def plot(self, out_dir: str | os.PathLike | None = None) -> list:
        """Path, tracking error and mover errors, and with the estimator its estimate:
        PNGs in ``out_dir`` (``path.png``, ``error.png``, ``mover_error.png``,
        ``estimate.png``; their paths are returned), or without it the open matplotlib
        figures (for a notebook or ``plt.show()``).

        Parameters
        ----------
        out_dir : path, optional
            Folder, created if missing.
        """
        from ..plotting import plot_run

        if out_dir is not None:
            out_dir = check_run_folder(out_dir, "Run.plot", "PNGs")
        return plot_run(self, out_dir)

    def animate(self, path: str | os.PathLike, **kw) -> Path:
        """Animate this run (mechanism, bent link, E trace, |E - E_d|).

        Parameters
        ----------
        path : path
            ``.gif`` (Pillow) or ``.mp4`` (needs ffmpeg).
        **kw
            ``fps``, ``speed``, ``magnification``, ``t_range`` ... of
            :func:`lambda_exu.visual.mechanism.animate_run`.
        """
        from ..visual.mechanism import animate_run

        return animate_run(self, path, **kw)


def _references(ff: Feedforward, t: np.ndarray) -> np.ndarray:
    """The feedforward's mover references at the times ``t``, shape (n, 2) [m]: a run's
    ``s_ff``, which :meth:`Run.load` compares bit for bit."""
    return np.column_stack([np.interp(t, ff.t, ff.s[:, k]) for k in range(2)])


def check_run_folder(path: str | os.PathLike, what: str, files: str) -> Path:
    """``path`` as the folder a run's files go to, refused if it names a file
    (``run.save("x.npz")`` would make a folder of that name); ``what`` and ``files``
    (what goes inside) for the message."""
    out = Path(path)
    trailing = str(path).endswith(("/", os.sep))  # "a.png/" is meant as a folder
    if not trailing and out.suffix.lower() in (".npz", ".json", ".png", ".csv", ".gif",
                                                ".mp4"):
        raise ParameterError(f"{what} writes a folder ({files} inside), but "
                             f"{str(path)!r} names a {out.suffix} file; allowed: a folder "
                             "name")
    return out


class CascadePair:
    """Both drive controllers with their references, as a model controller callback.

    The per-sample path is scalar Python on plain floats: the references, the current
    feedforward and the gain schedule are tabulated here as flat lists (no containers
    per sample, which would also wake the garbage collector), the state is read once
    per sample (``model.mover_positions()``, or with the curvature as well
    ``model.mover_positions_and_curvature()``: the controller protocol of
    :func:`~lambda_exu.models.assembly.build_model`) and nothing is interpolated with
    numpy. The ``curvature`` hook gets the sample index, the curvature, the mover
    references and s1 + s2 and returns corrections of the references.

    Attributes
    ----------
    off_grid_samples : int
        Samples taken off the controller's grid t0 + k h. After Exudyn halves a step
        where Newton fails on the steep rail friction its steps can stay shifted by
        half a step, the sample comes late and the velocity differences span the
        wrong interval: half or more of the samples with the 0.4 kg load (1491 of
        3000 on line-0.5, 3080 of 4500 on ellipse-2) before :func:`run_closed_loop`
        kept the steps on the grid (``sample_grid`` of
        :func:`~lambda_exu.models.assembly.build_model`); there it is 0.
    """

    def __init__(self, params: ManipulatorParameters, case: ControlCase,
                 ff: Feedforward, h: float, quantise: bool = True,
                 anti_windup: bool = True, curvature: CurvatureController | None = None,
                 motor: Drive | None = None, ee: EEFeedbackController | None = None
                 ) -> None:
        if ee is not None and ee.quantise:
            raise ParameterError("the EE controller's estimator rounds the positions it "
                                 "is given (quantise=True), but the cascade hands it the "
                                 "encoders' readings; allowed: an EEFeedbackController "
                                 "built with quantise=False")
        self.curvature = curvature
        self.ee = ee
        self._reads_curvature = curvature is not None or ee is not None
        schedule = gain_schedule(params)
        self.mass_over_kF = (schedule.nominal_mass / params.drive.force_constant).tolist()
        self.case = case
        self.h = h
        # the plant's motors (force constant, current loop, amplifier limit) under the
        # model's controller
        self.drive = [DriveController(params.drive, h, float(ff.s[0, k]), quantise,
                                      anti_windup, motor) for k in range(2)]
        self.nominal = case.gains
        self.t_ff0 = float(ff.t[0])
        self.dt_ff = float(ff.t[1] - ff.t[0])
        self.n_ff = ff.t.size
        self._s1, self._s2 = ff.s[:, 0].tolist(), ff.s[:, 1].tolist()
        self._v1, self._v2 = ff.v[:, 0].tolist(), ff.v[:, 1].tolist()
        # current feedforward for the middle of the held step, advanced by the current
        # loop's lag
        lead = h / 2 + params.drive.current_time_constant
        self._i1, self._i2 = (np.interp(ff.t + lead, ff.t, ff.i[:, k]).tolist()
                              for k in range(2))
        self.stroke = params.rails.stroke
        self.schedule = schedule if case.gain_scheduling else None
        self.friction = params.friction if case.friction_compensation else None
        self.fc_scale = params.friction.identified_fraction / params.drive.force_constant
        g = self.nominal
        self._Pv = float(g.Pv)
        if case.gain_scheduling:
            table = GainTable(schedule, g)
            self._gains, self._both = table, table.both
        else:
            fixed = (float(g.Pp), float(g.Pv), float(g.Iv))
            both = (float(g.Pp), float(g.Iv), float(g.Pp), float(g.Iv))
            self._gains, self._both = (lambda k, s_sum: fixed), (lambda s_sum: both)
        self.failure: str | None = None
        self.log_t: list[float] = []
        self._log_i1: list[float] = []
        self._log_i2: list[float] = []
        self.last_sample = -1
        self.off_grid_samples = 0
        self.held = (0.0, 0.0)
        self.believed = (0.0, 0.0)
        self.held_w: tuple[float, float] | None = None

    @property
    def log_i(self) -> list[tuple[float, float]]:
        """Current commands of both drives at the samples ``log_t`` [A]."""
        return list(zip(self._log_i1, self._log_i2))

    def gains(self, k: int, s_sum: float) -> CascadeGains:
        """Gains of mover ``k`` (0 or 1) at s1 + s2 = ``s_sum`` [m]."""
        return CascadeGains(*self._gains(k, s_sum))

    def __call__(self, model, t: float) -> tuple[float, float] | None:
        x = (t - self.t_ff0) / self.h
        sample = int(math.floor(x + 1e-6))
        if sample == self.last_sample:  # between samples: hold (integration substep)
            return self.held
        self.last_sample = sample
        if x - sample > 1e-6:
            self.off_grid_samples += 1
        j = min(max(int(round((t - self.t_ff0) / self.dt_ff)), 0), self.n_ff - 1)
        if self._reads_curvature:
            s1, s2, kappa = model.mover_positions_and_curvature()
        else:
            s1, s2 = model.mover_positions()
        s_sum = s1 + s2
        d1, d2 = self.drive
        r1, r2 = self._s1[j], self._s2[j]
        f1, f2 = self._i1[j], self._i2[j]
        if self.curvature is not None:
            c1, c2 = self.curvature.update(j, kappa, (r1, r2), s_sum)
            r1, r2 = r1 + c1, r2 + c2
            # the drives follow the corrections as position actuators: give them the
            # corrective acceleration as current feedforward too
            a = self.curvature.a
            f1 += self.mass_over_kF[0] * a[0]
            f2 += self.mass_over_kF[1] * a[1]
        if self.ee is not None:
            # self.believed: the forces of the step that ends now as the controllers
            # know them (the model's force constant and current loop on the commands;
            # the plant's motors may differ), the estimator's input
            sensor = self.ee.accelerometer
            accel = None if sensor is None else \
                sensor.measure(model.end_effector_acceleration(local=True))
            # the encoders' readings (the plant's resolution), as the drives read them
            c = self.ee.update(t, j, (d1.measure(s1), d2.measure(s2)), kappa, (r1, r2),
                               s_sum, self.believed, accel, self.held_w)
            if c is None:
                self.failure = f"{self.ee.failure}; stopped"
                return None
            r1, r2 = r1 + c[0], r2 + c[1]
            a1, a2, v_c1, v_c2 = self.ee.drive_terms
            f1 += self.mass_over_kF[0] * a1
            f2 += self.mass_over_kF[1] * a2
        if self.friction is not None:
            # compensation from the desired velocity: smooth, and the well-tuned
            # cascade keeps the mover close to it; the measured velocity would flip
            # the friction sign on encoder noise at rest
            w1, w2 = self._v1[j], self._v2[j]
            if self.ee is not None:
                # the end-effector loop's corrections move the movers too, at rest
                # as well: without compensation their stick-slip and the loop settle
                # into a growing limit cycle (E 0.18 mm off on average 1-1.5 s after
                # an unloaded motion, against 0.07 with it); slower corrections are
                # left out, as their rate changes sign on the estimate's noise
                if abs(v_c1) > CORRECTION_FRICTION_RATE:
                    w1 += v_c1
                if abs(v_c2) > CORRECTION_FRICTION_RATE:
                    w2 += v_c2
            f1 += self.fc_scale * stribeck_scalar(self.friction, w1)
            f2 += self.fc_scale * stribeck_scalar(self.friction, w2)
            if self.ee is not None:
                self.held_w = (w1, w2)  # the estimator's input of the next sample
        Pp1, Iv1, Pp2, Iv2 = self._both(s_sum)
        self.held = (d1.step(s1, r1, f1, Pp1, self._Pv, Iv1),
                     d2.step(s2, r2, f2, Pp2, self._Pv, Iv2))
        if self.ee is not None:
            self.believed = (d1.believed_force, d2.believed_force)
        for k, s, r in ((1, s1, r1), (2, s2, r2)):
            err = abs(s - r)
            if err > UNSTABLE_ERROR or abs(s) > self.stroke:
                self.failure = (f"mover {k} error {err:.3g} m at t = {t:.4g} s "
                                f"(s = {s:.4g} m, stroke +-{self.stroke:g} m, error "
                                f"bound {UNSTABLE_ERROR:g} m): closed loop unstable or "
                                "out of the stroke; stopped")
                return None
        self.log_t.append(t)
        self._log_i1.append(d1.i_cmd)
        self._log_i2.append(d2.i_cmd)
        return self.held


def camera_tail(params: ManipulatorParameters, traj: Trajectory) -> float:
    """Time a camera run must go on after the evaluation window [s]: one frame period
    (where the frames fall depends on the camera clock) and half an exposure.

    Parameters
    ----------
    params : ManipulatorParameters
        Its ``camera`` (the plant's: the camera is part of the rig).
    traj : Trajectory
        Its ``kind`` selects the frame rate.
    """
    return 1.0 / _frame_rate(params, traj) + params.camera.exposure / 2


def _frame_rate(params: ManipulatorParameters, traj: Trajectory) -> float:
    """The camera's frames per second on this kind of trajectory (section 2.2)."""
    cam = params.camera
    return cam.fps_ellipse if traj.kind == "ellipse" else cam.fps_line


def camera_error(params: ManipulatorParameters, traj: Trajectory, res: SimulationResult,
                 E_desired: np.ndarray, rng: np.random.Generator,
                 sync: str = "onset") -> np.ndarray:
    """|E_camera - E_desired| on the result's time grid, as the paper measures it: a
    reference calibration on the reference line's end points, then the run's video,
    synchronised where E has moved 2 mm in the video and in the simulation (section
    2.2; against the desired path instead, a sluggish loop that starts late would be
    shifted by its whole lag); ``sync="fit"`` fits the clock over the motion's first
    20 mm instead (:func:`~lambda_exu.models.sensors.camera_measurement`)."""
    cam, fps = params.camera, _frame_rate(params, traj)
    cal = calibrate_camera(cam, REFERENCE_LINE, rng)
    meas = camera_measurement(cam, fps, res.t, res.marker1, res.marker2, cal,
                              traj.position(0.0), res.t, res.E, traj.window[0], rng,
                              clock_offset=float(rng.uniform(0.0, 1.0 / fps)),
                              sync=sync)
    last, end = meas.t_frames[-1] - meas.offset, tracking_window(traj)[1]
    if last < end:
        # the synchronisation shifted the video's end into the window
        raise MeasurementError(f"the synchronised video ends at {last:.4g} s, inside the "
                               f"evaluation window (to {end:g} s): the run must last "
                               "longer (t_end)")
    inside = (res.t >= meas.t_frames[0] - meas.offset) & (res.t <= last)
    e = np.full(res.t.size, np.nan)
    e[inside] = np.linalg.norm(meas.at(res.t[inside]) - E_desired[inside], axis=1)
    return e


#: the parameters a feedforward depends on: the mechanism, its reduction and the motor
#: constant (i = F / k_F); sensors, camera, the current limit (checked when the
#: feedforward is made) and the extra load (never in a design model) do not enter
FEEDFORWARD_FIELDS = ("long_link.", "short_link.", "rails.", "end_effector.",
                      "reduction.", "drive.force_constant")


#: fields a run takes from the model (or the settings), never from the plant: a plant
#: that differs there would be recorded as a model error that was not simulated
MODEL_ONLY_FIELDS = {
    "drive.sample_time": "the controllers' sample time (or RunSettings.step)",
    "friction.identified_fraction": "how much of the friction the controllers know",
    "extra_load.mass": ("the mass build_model(load=True) mounts; a run's load is "
                        "RunSettings.load (--load)"),
}


def check_plant(params: ManipulatorParameters, plant: ManipulatorParameters) -> None:
    """Refuse a plant that differs from the model in :data:`MODEL_ONLY_FIELDS`.

    Parameters
    ----------
    params, plant : ManipulatorParameters
        Model and plant of a run.

    Raises
    ------
    ParameterError
        Naming the first such field, both values and what the field is.
    """
    for key, (a, b) in plant.difference(params).items():
        if key in MODEL_ONLY_FIELDS:
            raise ParameterError(f"plant {key} = {_fmt(a)} differs from the model's "
                                 f"{_fmt(b)}, but a run takes it from the model: "
                                 f"{MODEL_ONLY_FIELDS[key]}; give the plant the "
                                 "model's value")


def check_run(settings: RunSettings, params: ManipulatorParameters,
              plant: ManipulatorParameters) -> float:
    """What :func:`run_closed_loop` refuses before computing anything: a plant that
    differs from the model where a run takes the model's value (:func:`check_plant`),
    and an end time before the evaluation window (or, with the camera, before its
    last frame there).

    Parameters
    ----------
    settings : RunSettings
    params, plant : ManipulatorParameters
        Model and plant of the run.

    Returns
    -------
    float
        The run's end time [s].

    Raises
    ------
    ParameterError
    """
    check_plant(params, plant)
    traj = get_trajectory(settings.trajectory)
    window = tracking_window(traj)
    t_end = traj.t_end if settings.t_end is None else settings.t_end
    motion_end = traj.window[1]

    def whose(after: float) -> str:
        # not set, t_end is the trajectory's own end: its rest after the motion is short
        return "" if settings.t_end is not None else (
            f" (the trajectory's end: its rest_after = {traj.rest_after:g} s is shorter "
            f"than the {after:.4g} s needed after the motion)")

    if t_end < window[1]:
        raise ParameterError(f"t_end = {t_end:g} s{whose(window[1] - motion_end)} ends "
                             f"before the evaluation window [{window[0]:g}, "
                             f"{window[1]:g}] s of {traj.name!r}; allowed: t_end >= "
                             f"{window[1]:g} s")
    need = window[1] + camera_tail(plant, traj)
    if settings.measure != "ideal" and t_end < need:
        # rounded up, so that the bound printed is one that passes
        need = math.ceil(need * 1e3) / 1e3
        raise ParameterError(f"t_end = {t_end:g} s{whose(need - motion_end)} with measure "
                             f"= {settings.measure!r}: the camera's last frame must come "
                             f"after the evaluation window's end {window[1]:g} s; allowed: "
                             f"t_end >= {need:g} s")
    return t_end


#: a feedforward's desired E may differ from its trajectory's by this much [m]: the same
#: path evaluated again, bit for bit where nothing changed
PATH_TOLERANCE = 1e-9


def check_feedforward(ff: Feedforward, params: ManipulatorParameters,
                      case: ControlCase, traj: Trajectory) -> None:
    """Refuse a feedforward that was not computed for this model, case and trajectory.

    Parameters
    ----------
    ff : Feedforward
        Its ``meta["params"]`` records the model it was computed on.
    params : ManipulatorParameters
        The model in use; the fields in ``FEEDFORWARD_FIELDS`` (and the friction, for
        a feedforward that includes it) must agree.
    case : ControlCase
        Its inversion model must be the feedforward's.
    traj : Trajectory
        Must be the feedforward's trajectory: its name and its path at the
        feedforward's samples (within ``PATH_TOLERANCE``).

    Raises
    ------
    FeedforwardMismatch
        Naming the parameter fields that differ, or the model / trajectory.
    """
    if ff.model != case.feedforward:
        raise FeedforwardMismatch(f"case {case.number} uses a {case.feedforward} "
                                  f"feedforward; got a {ff.model} one")
    if ff.trajectory != traj.name:
        raise FeedforwardMismatch(f"feedforward of {ff.trajectory!r} used on trajectory "
                                  f"{traj.name!r}")
    # names can collide (two custom paths given the same name): the path itself
    off = np.linalg.norm(traj.position(ff.t) - ff.E, axis=1)
    if not off.max() <= PATH_TOLERANCE:
        k = int(np.nanargmax(off)) if np.isfinite(off).any() else 0
        raise FeedforwardMismatch(f"feedforward of {ff.trajectory!r} was computed for "
                                  f"another path than this trajectory {traj.name!r}: E "
                                  f"{off[k] * 1e3:.4g} mm apart at t = {ff.t[k]:.4g} s")
    record = ff.meta.get("params")
    if record is None:
        raise FeedforwardMismatch("feedforward records no model parameters "
                                  "(meta['params']): cannot check it against the model")
    fields = FEEDFORWARD_FIELDS + (("friction.",) if ff.meta.get("friction") else ())
    diff = {k: v for k, v in ManipulatorParameters.from_dict(record).difference(params)
            .items() if k.startswith(fields)}
    if diff:
        shown = ", ".join(f"{k} (feedforward {_fmt(a)}, model {_fmt(b)})"
                          for k, (a, b) in list(diff.items())[:4])
        more = f" and {len(diff) - 4} more" if len(diff) > 4 else ""
        raise FeedforwardMismatch(f"feedforward computed on other parameters than the "
                                  f"model: {shown}{more}; pass the model it was computed "
                                  "on as params=, the simulated one as plant=")


def _fmt(value: Any) -> str:
    return f"{value:.6g}" if isinstance(value, float) else repr(value)


def gauge_bridge(params: ManipulatorParameters, plant: ManipulatorParameters, seed: int,
                 stream: int, h: float) -> StrainGaugeBridge:
    """The strain-gauge bridge a closed-loop run gives a controller: the plant's chain,
    calibrated with the model's data sheet, its noise from stream ``stream`` of the
    run's ``seed`` (1: the first controller on the gauge, 2: a second one).

    Parameters
    ----------
    params, plant : ManipulatorParameters
        Model (the data sheet the calibration assumes) and plant (the real chain).
    seed : int
        The run's noise seed.
    stream : int
        Noise stream of this bridge.
    h : float
        Sample time [s].
    """
    return StrainGaugeBridge(plant.gauge, np.random.default_rng([seed, stream]), h,
                             assumed=params.gauge)


#: the end-effector loop's settings objects (keywords of :func:`run_closed_loop`) and
#: the ``feedback`` they apply to
LOOP_DESIGNS = {"ee_design": ("ee",), "estimator": ("ee", "observe")}


def check_loop_designs(settings: RunSettings, ee_design: EEFeedbackDesign | None = None,
                       estimator: EstimatorSettings | None = None,
                       names: dict[str, str] | None = None,
                       h: float | None = None) -> None:
    """Refuse an end-effector design or estimator settings given for a run whose
    ``feedback`` does not use them (:data:`LOOP_DESIGNS`), and estimator refresh
    counts that do not hold together at the run's sample time.

    Parameters
    ----------
    settings : RunSettings
        The run.
    ee_design : EEFeedbackDesign, optional
        Given design.
    estimator : EstimatorSettings, optional
        Given estimator settings.
    names : dict, optional
        How the error names them, by "ee_design" and "estimator" (default the
        keywords, ``ee_design=``; a sweep names its keys, the CLI its options).
    h : float, optional
        The run's controller sample time [s]; with it a given ``relinearise`` is
        checked against ``relinearise_max`` resolved there
        (:meth:`~lambda_exu.estimation.filter.EstimatorSettings.refresh_samples`).

    Raises
    ------
    ParameterError
        Naming the keyword and the feedback it applies to, or the refresh counts.
    """
    for name, value in (("ee_design", ee_design), ("estimator", estimator)):
        applies = LOOP_DESIGNS[name]
        if value is not None and settings.feedback not in applies:
            what = f"{name}=" if names is None else names[name]
            raise ParameterError(f"{what} applies to feedback = "
                                 f"{' or '.join(repr(a) for a in applies)} only, not "
                                 f"{settings.feedback!r}")
    if estimator is not None and h is not None:
        estimator.refresh_samples(h)


def run_closed_loop(settings: RunSettings | None = None, /, *,
                    params: ManipulatorParameters | None = None,
                    plant: ManipulatorParameters | None = None,
                    feedforward: Feedforward | None = None,
                    ee_design: EEFeedbackDesign | None = None,
                    estimator: EstimatorSettings | None = None, **overrides: Any) -> Run:
    """Closed-loop run of a Table 1 case on a trajectory.

    Parameters
    ----------
    settings : RunSettings, optional
        What to run (case, trajectory, load, measurement, curvature control, ...);
        default ``RunSettings()``.
    params : ManipulatorParameters, optional
        The model: feedforward, gain schedule, friction compensation and curvature
        design are computed on it. Default: the reference parameters.
    plant : ManipulatorParameters, optional
        What Exudyn simulates; default ``params`` (no model error).
    feedforward : Feedforward, optional
        Precomputed feedforward; it must have been computed on ``params`` for the
        case's inversion model and the trajectory (checked). Default: from the cache.
    ee_design : EEFeedbackDesign, optional
        Bryson scales of the end-effector LQR (``feedback = "ee"`` only); default
        ``EEFeedbackDesign()``.
    estimator : EstimatorSettings, optional
        Noise model and refresh rate of the end-effector estimator (``feedback`` "ee"
        or "observe" only); default ``EstimatorSettings()``.
    **overrides
        Fields of :class:`RunSettings` that replace those of ``settings``, e.g.
        ``run_closed_loop(case=4, trajectory="line-2", load=0.4)``.

    Returns
    -------
    Run
        Signals, :class:`RunMetrics` and metadata.

    Raises
    ------
    TypeError
        For a keyword that is not a setting, or ``params``, ``plant``, ``ee_design``
        or ``estimator`` of another type.
    ParameterError
        For a setting outside its range, or one that does not apply (e.g.
        ``aggressiveness`` without the LQR).
    FeedforwardMismatch
        A feedforward of another model, case or trajectory.
    ControlError
        The loop went unstable; the simulation is stopped at that point.

    Examples
    --------
    >>> run = run_closed_loop(case=1, trajectory="line-0.5")       # doctest: +SKIP
    >>> run.metrics.e_max                                          # doctest: +SKIP
    """
    if settings is not None and not isinstance(settings, RunSettings):
        # a dict or a case number read as settings failed on .replace
        hint = ("RunSettings.from_dict(d) or run_closed_loop(**d)" if isinstance(
            settings, dict) else "RunSettings(case=1), or case=... as a keyword")
        raise TypeError(f"settings must be RunSettings (e.g. {hint}), not "
                        f"{type(settings).__name__}")
    settings = (RunSettings() if settings is None else settings).replace(**overrides)
    params = ManipulatorParameters() if params is None else params
    plant = params if plant is None else plant
    for name, value, cls, example in (
            ("params", params, ManipulatorParameters, "ManipulatorParameters.from_json(text)"),
            ("plant", plant, ManipulatorParameters, "params.updated({...})"),
            ("ee_design", ee_design, EEFeedbackDesign, "EEFeedbackDesign(hold_band=1e-4)"),
            ("estimator", estimator, EstimatorSettings, "EstimatorSettings(relinearise=5)")):
        if value is not None and not isinstance(value, cls):
            raise TypeError(f"{name} must be {cls.__name__} (e.g. {example}), not "
                            f"{type(value).__name__}")
    st = settings
    h = st.sample_time(params)
    check_loop_designs(st, ee_design, estimator, h=h)
    t_end = check_run(st, params, plant)
    case = get_case(st.case)
    traj = get_trajectory(st.trajectory)
    window = tracking_window(traj)
    if feedforward is None:
        feedforward = cached_feedforward(params, st.trajectory, case.feedforward, h)
    check_feedforward(feedforward, params, case, traj)
    ff = feedforward
    if st.curvature == "lqr" and st.x_max is None and not has_curvature(ff):
        # a rigid feedforward has no curvature to take Bryson's scales from: the LQR
        # is designed as with the elastic one (the same model and path), and the run
        # records them
        st = st.replace(x_max=state_maxima(design_mode(params), cached_feedforward(
            params, st.trajectory, "elastic", h)))
    cc = None
    if st.curvature != "off":
        bridge = gauge_bridge(params, plant, st.seed, 1, h)
        cc = CurvatureController(params, st.curvature, ff, bridge, h, st.Pcc,
                                 st.aggressiveness, st.high_pass, st.x_max)
    ee = None
    ee_design = EEFeedbackDesign() if ee_design is None else ee_design
    estimator = EstimatorSettings() if estimator is None else estimator
    if st.feedback != "off":
        # the curvature controller's noise stream; a second bridge's when both run
        ee_bridge = gauge_bridge(params, plant, st.seed, 1 if cc is None else 2, h)
        accelerometer = None
        if st.accelerometer:
            # its own noise stream: the bridges' stay as they are without it
            accelerometer = AccelerometerSensor(Accelerometer(), np.random.default_rng(
                [st.seed, 3]), h)
        ee = EEFeedbackController(params, ff, h, ee_bridge, ee_design, estimator,
                                  close_loop=st.feedback == "ee",
                                  accelerometer=accelerometer)
    ctrl = CascadePair(params, case, ff, h, st.quantise, st.anti_windup, cc,
                       motor=plant.drive, ee=ee)
    model = build_model(plant, s0=(float(ff.s[0, 0]), float(ff.s[0, 1])),
                        actuation="force", controller=ctrl, load=st.load,
                        flexible=st.flexible,
                        friction=plant.friction if st.friction else None,
                        sample_grid=(ctrl.t_ff0, h))
    # the end onto the sample grid: the integration steps are then h / substeps (from
    # an end off the grid Exudyn makes every step a little shorter than h, and the
    # steps that end just short of a sample leave slivers of steps behind)
    t_end = math.ceil(t_end / h - 1e-9) * h
    try:
        res = integrate(model, t_end, h / st.substeps)
    except RuntimeError:
        if ctrl.failure is None:
            raise
    if ctrl.failure is not None:
        raise ControlError(ctrl.failure)
    t = res.t
    E_d = traj.position(t)
    e = np.linalg.norm(res.E - E_d, axis=1)
    s_ff = _references(ff, t)
    # current commands are held from each sample: align to the result's time grid
    log_t = np.asarray(ctrl.log_t)
    log_i = np.asarray(ctrl.log_i)
    i = np.column_stack([np.interp(t, log_t, log_i[:, k], left=0.0) for k in range(2)])
    ideal = error_metrics(t, e, window)
    if st.measure != "ideal":
        e = camera_error(plant, traj, res, E_d, np.random.default_rng(st.seed),
                         sync="fit" if st.measure == "camera-fit" else "onset")
    em = error_metrics(t, e, window)
    overshoot = error_metrics(t, e, (traj.window[1], window[1]))["max"]
    mm = error_metrics(t, res.s - s_ff, window)
    kappa = res.kappa
    after = t > traj.window[1]
    peak = np.abs(kappa[(t >= traj.window[0]) & ~after]).max() if kappa.any() else 0.0
    # at rest the linkage is statically determinate: the feedforward's end curvature
    # (0 for a rigid one) is the rest value whatever the load
    rest = 0.0 if ff.kappa is None else float(ff.kappa[-1])
    outside = after & (np.abs(kappa - rest) > SETTLE_FRACTION * peak)
    settling = float(t[outside][-1] - traj.window[1]) if outside.any() else 0.0
    settled = not np.any(outside & (t > t[-1] - SETTLE_HOLD))
    s_cc = np.zeros((t.size, 2))
    if cc is not None and cc.log:
        log = np.asarray(cc.log)
        for k in range(2):
            s_cc[:, k] = np.interp(t, log_t[:len(log)], log[:, 2 + k])
    estimate, extra = None, {}
    clipped = (0, 0) if cc is None else tuple(int(c) for c in cc.clipped)
    if ee is not None:
        estimate = ee.estimator.result()
        extra = estimation_metrics(estimate, t, res.E, traj.window)
        log = ee.log
        if len(log):
            for k in range(2):
                s_cc[:, k] += np.interp(t, log[:, 0], log[:, 1 + k])
            clipped = tuple(int(a + b) for a, b in zip(clipped, ee.clipped))
    pair = lambda x: (float(x[0]), float(x[1]))  # noqa: E731
    metrics = RunMetrics(
        e_rms=float(em["rms"]), e_max=float(em["max"]), end_overshoot=float(overshoot),
        ideal_e_rms=float(ideal["rms"]), ideal_e_max=float(ideal["max"]),
        mover_e_rms=pair(mm["rms"]), mover_e_max=pair(mm["max"]),
        peak_current=pair(np.abs(i).max(axis=0)),
        saturated_steps=tuple(d.saturated_steps for d in ctrl.drive),
        window=pair(window), curvature_settling_time=settling,
        curvature_settled=bool(settled), kappa_max=float(np.abs(kappa).max()),
        max_correction=pair(np.abs(s_cc).max(axis=0)),
        clipped_corrections=clipped, off_grid_samples=int(ctrl.off_grid_samples),
        amplifier_clipped_steps=tuple(d.amplifier_clipped_steps for d in ctrl.drive),
        **extra)
    saturated = math.ceil(SATURATION_TIME / h - 1e-9)  # samples
    for k, (n, m) in enumerate(zip(metrics.saturated_steps,
                                    metrics.amplifier_clipped_steps), 1):
        if max(n, m) >= saturated:
            # the scores are then the saturated loop's: a case of one's own with high
            # gains ran 0.45 m off without a word
            which = (f"the controller's limit for {n * h * 1e3:.0f} ms" if n >= m else
                     f"the plant amplifier's limit for {m * h * 1e3:.0f} ms")
            warnings.warn(f"drive {k}: current at {which} ({max(n, m)} samples): the "
                          "cascade ran open there, and the scores are the saturated "
                          "loop's", RuntimeWarning, stacklevel=2)
    meta = {"settings": st.to_dict(), "case": case.number, "trajectory": traj.name,
            "lqr": None if cc is None or cc.schedule is None else
            {"R": cc.schedule.R, "x_max": list(cc.schedule.x_max)},
            "feedforward": ff.model, "step": h,
            "gain_scheduling": case.gain_scheduling,
            "friction_compensation": case.friction_compensation,
            "gains": dataclasses.asdict(case.gains), "params": params.to_dict(),
            "plant": plant.to_dict(), "plant_difference": plant.difference(params),
            "versions": versions()}
    # the loop's settings beside the run's: a saved run says what it ran with
    if st.feedback != "off":
        meta["estimator"] = dataclasses.asdict(estimator)
    if st.feedback == "ee":
        meta["ee_design"] = dataclasses.asdict(ee_design)
    return Run(res, ff, E_d, e, s_ff, i, metrics, st, meta, s_cc, estimate)
