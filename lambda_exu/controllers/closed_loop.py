"""Closed-loop simulation: feedforward + cascade drive control inside Exudyn's integration.

The two drive controllers run in a pre-step user function (sampled with zero-order hold
at the controller sample time = the integration step); the rail friction of the plant
is a connector inside the implicit integrator.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..inversion.elastic import elastic_feedforward
from ..inversion.feedforward import Feedforward
from ..inversion.rigid import rigid_feedforward
from ..inversion.trajectories import REFERENCE_LINE, Trajectory, get_trajectory
from ..models.assembly import build_model
from ..models.friction import stribeck_scalar
from ..models.parameters import ManipulatorParameters
from ..models.sensors import StrainGaugeBridge, calibrate_camera, camera_measurement
from ..models.simulation import SimulationResult, simulate as integrate
from ..storage import save_npz_atomic, versions, write_text_atomic
from .cascade import CascadeGains, DriveController
from .cases import ControlCase, get_case
from .curvature import HIGH_PASS, LQR_AGGRESSIVENESS, CurvatureController
from .ee_feedback import EEFeedbackController, EEFeedbackDesign
from ..estimation.filter import EstimateLog, EstimatorSettings
from .scheduling import gain_schedule

#: a mover error beyond this is an unstable or hopeless control loop [m]
UNSTABLE_ERROR = 0.05
#: the evaluation window ends this long after the motion [s] (parameters.md)
EVALUATION_TAIL = 0.5
#: residual vibration has settled once |kappa - kappa_rest| stays below this share of
#: the peak curvature during the motion
SETTLE_FRACTION = 0.1
#: ... and stays there over the run's last SETTLE_HOLD [s] (longer than a period of the
#: first mode, 0.35 s with the 0.4 kg load); otherwise the run ends unsettled
SETTLE_HOLD = 0.5


class ControlError(RuntimeError):
    """The closed loop went unstable (or ran into the stroke) and was stopped."""


@lru_cache(maxsize=32)
def cached_feedforward(params: ManipulatorParameters, trajectory: str, model: str,
                       dt: float) -> Feedforward:
    """Feedforward of a named reference trajectory, computed once per process."""
    invert = elastic_feedforward if model == "elastic" else rigid_feedforward
    return invert(params, trajectory, dt=dt)


def tracking_window(traj: Trajectory) -> tuple[float, float]:
    """Evaluation window [t0, t0 + T + 0.5 s] of e_rms and e_max."""
    t0, t1 = traj.window
    return t0, t1 + EVALUATION_TAIL


def error_metrics(t: np.ndarray, e: np.ndarray, window: tuple[float, float]) -> dict:
    """rms and max of an error signal (..., k) over ``window``."""
    m = (t >= window[0]) & (t <= window[1])
    if not m.any():
        raise ValueError(f"evaluation window {window} s holds no samples")
    if not np.all(np.isfinite(e[m])):
        raise ValueError(f"error signal has NaN samples inside the window {window} s")
    ew = e[m]
    return {"rms": np.sqrt(np.mean(ew**2, axis=0)).tolist(),
            "max": np.abs(ew).max(axis=0).tolist()}


def estimation_metrics(est: EstimateLog, t: np.ndarray, E: np.ndarray,
                       motion: tuple[float, float]) -> dict:
    """Estimation error |E_est - E| during the motion (rms, max) [m] and the mean
    normalised errors: NEES of E (2 degrees of freedom if consistent) and NIS of the
    innovations (3) over the motion."""
    m = (est.t >= motion[0]) & (est.t <= motion[1])
    err = est.error(t, E)[m]
    return {"estimate_e_rms": float(np.sqrt(np.mean(err**2))),
            "estimate_e_max": float(err.max()),
            "estimate_nees": float(est.nees(t, E)[m].mean()),
            "estimate_nis": float(est.nis[m].mean()),
            "estimate_mass_end": float(est.mass[-1])}


@dataclass
class Run:
    """Result of one closed-loop simulation.

    Attributes
    ----------
    result : SimulationResult
        Raw signals of the model.
    ff : Feedforward
    E_desired : ndarray, shape (n, 2) [m]
    e : ndarray, shape (n,)
        |E - E_desired| [m].
    s_ff : ndarray, shape (n, 2)
        Mover references [m].
    i : ndarray, shape (n, 2)
        Current commands [A].
    metrics : dict
        e_rms, e_max, end_overshoot [m], mover e_rms / e_max [m], peak currents [A],
        curvature_settling_time [s] (a lower bound where curvature_settled is False:
        still vibrating when the run ends).
    meta : dict
        Case, trajectory, parameters, versions.
    """

    result: SimulationResult
    ff: Feedforward
    E_desired: np.ndarray
    e: np.ndarray
    s_ff: np.ndarray
    i: np.ndarray
    metrics: dict
    meta: dict = field(default_factory=dict)
    s_cc: np.ndarray | None = None
    """Curvature-controller corrections of the mover references [m]."""
    estimate: EstimateLog | None = None
    """End-effector estimator outputs (``feedback`` "ee" or "observe")."""

    @property
    def t(self) -> np.ndarray:
        return self.result.t

    @property
    def mover_error(self) -> np.ndarray:
        return self.result.s - self.s_ff

    def save(self, out_dir: str | os.PathLike, plots: bool = True) -> Path:
        """Write ``run.npz`` (atomic, meta inside), ``run.json`` and PNGs to a folder."""
        out = Path(out_dir)
        r = self.result
        arrays = {"t": r.t, "E": r.E, "E_desired": self.E_desired, "e": self.e,
                  "s": r.s, "s_ff": self.s_ff, "v": r.v, "i": self.i, "F": r.F,
                  "kappa": r.kappa, "q_modal": r.q_modal, "marker1": r.marker1,
                  "marker2": r.marker2}
        if self.s_cc is not None:
            arrays["s_cc"] = self.s_cc
        if self.estimate is not None:
            est = self.estimate
            arrays.update({"estimate_t": est.t, "E_est": est.E, "E_est_t": est.E_t,
                           "P_E": est.P_E, "q_e_est": est.q_e, "mass_est": est.mass,
                           "bias_est": est.bias, "nis": est.nis})
        meta = dict(self.meta, metrics=self.metrics)
        save_npz_atomic(out / "run.npz", arrays, meta)
        write_text_atomic(out / "run.json", json.dumps(meta, indent=2))
        if plots:
            from ..plotting import plot_run

            plot_run(self, out)
        return out


class CascadePair:
    """Both drive controllers with their references, as a model controller callback."""

    def __init__(self, params: ManipulatorParameters, case: ControlCase,
                 ff: Feedforward, h: float, quantise: bool = True,
                 anti_windup: bool = True, curvature: CurvatureController | None = None,
                 ee: EEFeedbackController | None = None) -> None:
        self.curvature = curvature
        self.ee = ee
        schedule = gain_schedule(params)
        self.mass_over_kF = schedule.nominal_mass / params.drive.force_constant
        self.case = case
        self.h = h
        self.drive = [DriveController(params.drive, h, float(ff.s[0, k]), quantise,
                                      anti_windup) for k in range(2)]
        self.nominal = case.gains
        self.t_ff0 = float(ff.t[0])
        self.dt_ff = float(ff.t[1] - ff.t[0])
        self.n_ff = ff.t.size
        # references as plain lists: scalar indexing in the hot path
        self.s_ref = ff.s.tolist()
        self.v_ref = ff.v.tolist()
        # current feedforward for the middle of the held step, advanced by the current
        # loop's lag
        lead = h / 2 + params.drive.current_time_constant
        self.i_ref = np.column_stack([np.interp(ff.t + lead, ff.t, ff.i[:, k])
                                      for k in range(2)]).tolist()
        self.stroke = params.rails.stroke
        self.schedule = schedule if case.gain_scheduling else None
        self.friction = params.friction if case.friction_compensation else None
        self.fc_scale = params.friction.identified_fraction / params.drive.force_constant
        self.failure: str | None = None
        self.log_t: list[float] = []
        self.log_i: list[tuple[float, float]] = []
        self.last_sample = -1
        self.held = (0.0, 0.0)

    def gains(self, k: int, s_sum: float) -> CascadeGains:
        if self.schedule is None:
            return self.nominal
        return self.schedule.gains(self.nominal, k, s_sum)

    def __call__(self, model, t: float) -> tuple[float, float] | None:
        sample = int(math.floor((t - self.t_ff0) / self.h + 1e-6))
        if sample == self.last_sample:  # between samples: hold (integration substep)
            return self.held
        self.last_sample = sample
        j = min(max(int(round((t - self.t_ff0) / self.dt_ff)), 0), self.n_ff - 1)
        s, _ = model.mover_state()
        s_sum = s[0] + s[1]
        s_ref = self.s_ref[j]
        if self.curvature is not None:
            s_cc = self.curvature.update(j, model.current_curvature(), s_ref, s_sum)
            s_ref = (s_ref[0] + s_cc[0], s_ref[1] + s_cc[1])
        if self.ee is not None:
            # self.held: the forces of the step that ends now (the estimator's input)
            s_c = self.ee.update(t, j, s, model.current_curvature(), s_ref, s_sum,
                                 self.held)
            if s_c is None:
                self.failure = f"{self.ee.failure}; stopped"
                return None
            s_ref = (s_ref[0] + s_c[0], s_ref[1] + s_c[1])
        out = []
        for k in range(2):
            i_ff = self.i_ref[j][k]
            if self.curvature is not None:
                # the drives follow the corrections as position actuators: give them the
                # corrective acceleration as current feedforward too
                i_ff += self.mass_over_kF[k] * self.curvature.a[k]
            if self.ee is not None:
                i_ff += self.mass_over_kF[k] * self.ee.a[k]
            if self.friction is not None:
                # compensation from the desired velocity: smooth, and the well-tuned
                # cascade keeps the mover close to it; the measured velocity would
                # flip the friction sign on encoder noise at rest
                i_ff += self.fc_scale * stribeck_scalar(self.friction, self.v_ref[j][k])
            out.append(self.drive[k].update(s[k], s_ref[k], i_ff, self.gains(k, s_sum)))
            err = abs(s[k] - s_ref[k])
            if err > UNSTABLE_ERROR or abs(s[k]) > self.stroke:
                self.failure = (f"mover {k + 1} error {err:.3g} m at t = {t:.4g} s "
                                f"(s = {s[k]:.4g} m, stroke +-{self.stroke:g} m, error "
                                f"bound {UNSTABLE_ERROR:g} m): closed loop unstable or "
                                "out of the stroke; stopped")
                return None
        self.log_t.append(t)
        self.log_i.append((self.drive[0].i_cmd, self.drive[1].i_cmd))
        self.held = (out[0], out[1])
        return self.held


def camera_error(params: ManipulatorParameters, traj: Trajectory, res: SimulationResult,
                 E_desired: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """|E_camera - E_desired| on the result's time grid, as the paper measures it: a
    reference calibration on the reference line's end points, then the run's video,
    synchronised where E has moved 2 mm in the video and in the simulation (section
    2.2; against the desired path instead, a sluggish loop that starts late would be
    shifted by its whole lag)."""
    cam = params.camera
    fps = cam.fps_ellipse if traj.kind == "ellipse" else cam.fps_line
    cal = calibrate_camera(cam, REFERENCE_LINE, rng)
    meas = camera_measurement(cam, fps, res.t, res.marker1, res.marker2, cal,
                              traj.position(0.0), res.t, res.E, traj.window[0], rng,
                              clock_offset=float(rng.uniform(0.0, 1.0 / fps)))
    inside = (res.t >= meas.t_frames[0] - meas.offset) & \
        (res.t <= meas.t_frames[-1] - meas.offset)
    e = np.full(res.t.size, np.nan)
    e[inside] = np.linalg.norm(meas.at(res.t[inside]) - E_desired[inside], axis=1)
    return e


def simulate(case: int | ControlCase, trajectory: str | Trajectory, load: float = 0.0,
             params: ManipulatorParameters | None = None, *,
             feedforward: Feedforward | None = None, step: float | None = None,
             friction: bool = True, quantise: bool = True, flexible: bool = True,
             t_end: float | None = None, anti_windup: bool = True,
             substeps: int = 1, measure: str = "ideal", seed: int = 0,
             curvature: str = "off", Pcc: float = 1.0,
             aggressiveness: float = LQR_AGGRESSIVENESS, high_pass: float = HIGH_PASS,
             x_max: tuple[float, float] | None = None, feedback: str = "off",
             ee_design: EEFeedbackDesign = EEFeedbackDesign(),
             estimator: EstimatorSettings = EstimatorSettings(),
             design_params: ManipulatorParameters | None = None) -> Run:
    """Closed-loop run of a Table 1 case on a trajectory.

    Parameters
    ----------
    case : int or ControlCase
        1-4 (Table 1) or a custom case.
    trajectory : str or Trajectory
    load : float
        Extra load mass at 0.98 m [kg], unknown to the feedforward.
    params : ManipulatorParameters, optional
    feedforward : Feedforward, optional
        Precomputed feedforward; default: the case's model (cached per process).
    step : float, optional
        Controller sample time [s]; default ``params.drive.sample_time``.
    measure : {"ideal", "camera"}
        How E is measured for e_rms / e_max: exactly, or by the emulated camera
        (calibration, exposure, pixels, centroid noise, 2 mm synchronisation).
    seed : int
        Seed of the measurement noise (same seed, bit-identical result).
    curvature : {"off", "p", "lqr"}
        Curvature control on top of the drives (section 4), from the emulated
        strain-gauge bridge (noise seeded with ``seed``).
    Pcc : float
        P gain of the curvature controller, and the LQR's matching target [m^2/s].
    aggressiveness : float
        LQR velocity gain relative to the P controller's; the default matches the P
        controller's largest correction on the loaded line (``LQR_AGGRESSIVENESS``).
    high_pass : float
        Corner of the curvature controller's drift high-pass [Hz].
    x_max : (float, float), optional
        LQR's Bryson scales (|q~_m|, |q~_m'|); default: the feedforward's first-mode
        maxima (needed explicitly with a rigid feedforward).
    substeps : int
        Integration steps per controller sample. The generalized-alpha integrator
        blends the accelerations of consecutive steps, so a force held per step acts
        about half a step late; substeps resolve the zero-order hold (1 = fastest).
    friction : bool
        Rail friction in the plant.
    quantise : bool
        Encoder quantisation.
    flexible : bool
        Flexible (default) or rigid plant model.
    t_end : float, optional
        End time [s]; default the trajectory's end.
    anti_windup : bool
        Conditional integration of the velocity PI while saturated.
    feedback : {"off", "ee", "observe"}
        End-effector feedback from the online estimate of E (encoders, gauge bridge
        noise seeded with ``seed``, current commands), instead of curvature control;
        "observe" runs the estimator only (``run.estimate``) under any controller.
    ee_design, estimator : EEFeedbackDesign, EstimatorSettings
        LQR scales and the estimator's noise model.
    design_params : ManipulatorParameters, optional
        Model of the estimator and the EE controller; default ``params``.

    Raises
    ------
    ControlError
        The loop went unstable; the simulation is stopped at that point.
    """
    params = ManipulatorParameters() if params is None else params
    if measure not in ("ideal", "camera"):
        raise ValueError(f"measure = {measure!r}; allowed: 'ideal', 'camera'")
    case = get_case(case)
    traj = get_trajectory(trajectory)
    h = params.drive.sample_time if step is None else float(step)
    if feedforward is None:
        if not isinstance(trajectory, str):
            feedforward = (elastic_feedforward if case.feedforward == "elastic"
                           else rigid_feedforward)(params, traj, dt=h)
        else:
            feedforward = cached_feedforward(params, traj.name, case.feedforward, h)
    ff = feedforward
    if curvature not in ("off", "p", "lqr"):
        raise ValueError(f"curvature = {curvature!r}; allowed: 'off', 'p', 'lqr'")
    if curvature != "off" and not flexible:
        raise ValueError("curvature control needs the flexible model (flexible=True)")
    cc = None
    if curvature != "off":
        bridge = StrainGaugeBridge(params.gauge, np.random.default_rng([seed, 1]), h)
        cc = CurvatureController(params, curvature, ff, bridge, h, Pcc, aggressiveness,
                                 high_pass, x_max)
    if feedback not in ("off", "ee", "observe"):
        raise ValueError(f"feedback = {feedback!r}; allowed: 'off', 'ee', 'observe'")
    if feedback == "ee" and curvature != "off":
        raise ValueError("feedback = 'ee' replaces curvature control (its LQR damps the "
                         "first mode itself): use curvature = 'off'")
    if feedback != "off" and not flexible:
        raise ValueError(f"feedback = {feedback!r} needs the flexible model (flexible=True)")
    ee = None
    if feedback != "off":
        # the curvature controller's noise stream; a second bridge's when both run
        ee_bridge = StrainGaugeBridge(params.gauge, np.random.default_rng(
            [seed, 1 if cc is None else 2]), h)
        ee = EEFeedbackController(params if design_params is None else design_params, ff,
                                  h, ee_bridge, ee_design, estimator,
                                  close_loop=feedback == "ee")
    ctrl = CascadePair(params, case, ff, h, quantise, anti_windup, cc, ee)
    model = build_model(params, s0=(float(ff.s[0, 0]), float(ff.s[0, 1])),
                        actuation="force", controller=ctrl, load=load, flexible=flexible,
                        friction=params.friction if friction else None)
    t_end = traj.t_end if t_end is None else t_end
    try:
        res = integrate(model, t_end, h / substeps)
    except RuntimeError:
        if ctrl.failure is None:
            raise
    if ctrl.failure is not None:
        raise ControlError(ctrl.failure)
    t = res.t
    E_d = traj.position(t)
    e = np.linalg.norm(res.E - E_d, axis=1)
    s_ff = np.column_stack([np.interp(t, ff.t, ff.s[:, k]) for k in range(2)])
    # current commands are held from each sample: align to the result's time grid
    log_t = np.asarray(ctrl.log_t)
    log_i = np.asarray(ctrl.log_i)
    i = np.column_stack([np.interp(t, log_t, log_i[:, k], left=0.0) for k in range(2)])
    window = tracking_window(traj)
    ideal = error_metrics(t, e, window)
    if measure == "camera":
        e = camera_error(params, traj, res, E_d, np.random.default_rng(seed))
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
    metrics = {"e_rms": em["rms"], "e_max": em["max"], "end_overshoot": overshoot,
               "mover_e_rms": mm["rms"],
               "mover_e_max": mm["max"], "peak_current": np.abs(i).max(axis=0).tolist(),
               "saturated_steps": [d.saturated_steps for d in ctrl.drive],
               "window": list(window), "measure": measure, "seed": seed,
               "ideal_e_rms": ideal["rms"], "ideal_e_max": ideal["max"],
               "curvature_settling_time": settling, "curvature_settled": settled,
               "kappa_max": float(np.abs(kappa).max()),
               "clipped_corrections": [] if cc is None else list(cc.clipped),
               "max_correction": np.abs(s_cc).max(axis=0).tolist()}
    estimate = None
    if ee is not None:
        estimate = ee.estimator.result()
        metrics.update(estimation_metrics(estimate, t, res.E, traj.window))
        if ee.log:
            log = np.asarray(ee.log)
            for k in range(2):
                s_cc[:, k] += np.interp(t, log[:, 0], log[:, 1 + k])
            metrics["max_correction"] = np.abs(s_cc).max(axis=0).tolist()
            metrics["clipped_corrections"] = list(ee.clipped)
    meta = {"case": case.number, "trajectory": traj.name, "load": load,
            "measure": measure, "seed": seed, "curvature": curvature, "Pcc": Pcc,
            "aggressiveness": aggressiveness, "high_pass": high_pass,
            "feedback": feedback,
            "lqr": None if cc is None or cc.schedule is None else
            {"R": cc.schedule.R, "x_max": list(cc.schedule.x_max)},
            "feedforward": ff.model, "step": h, "friction": friction,
            "gain_scheduling": case.gain_scheduling,
            "friction_compensation": case.friction_compensation,
            "gains": case.gains.__dict__, "params": params.to_dict(),
            "versions": versions()}
    return Run(res, ff, E_d, e, s_ff, i, metrics, meta, s_cc, estimate)
