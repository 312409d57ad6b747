"""Settings of a closed-loop run: one frozen, validated dataclass and its defaults.

:class:`RunSettings` is the single declaration of what a closed-loop run can be asked
for. The command line (``lambda-exu simulate``), the sweep and robustness keys, their
choices, ranges, units and defaults are all derived from its fields, so a new option is
added here and nowhere else.

The physical parameters are not settings: they live in
:class:`~lambda_exu.models.parameters.ManipulatorParameters`, of which a run takes two
sets, the *model* (``params``: what the feedforward and the controllers are designed
on) and the *plant* (``plant``: what Exudyn simulates).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..models.parameters import ManipulatorParameters
from .._checks import is_int, is_real, named_fields, plain, plain_scalar
from ..exceptions import ParameterError
from ..inversion.trajectories import TRAJECTORY_NAMES, Trajectory
from .cascade import CascadeGains
from .cases import CASES, ControlCase

__all__ = ["RunSettings", "HIGH_PASS", "LQR_AGGRESSIVENESS", "PCC", "check_setting",
           "setting_fields"]

#: P gain of the curvature controller, eq. (8) [m^2/s] (the paper's value)
PCC = 1.0
#: corner of the high-pass on the curvature controller's corrective accelerations [Hz]:
#: low against 1 / T so that the corrections of the acceleration and deceleration
#: phases cancel (README lists the measured trade-off from 0.1 to 0.5 Hz)
HIGH_PASS = 0.2
#: LQR aggressiveness: the paper's rule (largest mover correction equal to the P
#: controller's, Pcc = 1) on line-0.5 with the 0.4 kg load, found by
#: :func:`~lambda_exu.controllers.tuning.match_lqr_corrections` (a test re-runs it)
LQR_AGGRESSIVENESS = 0.92


def _setting(default: Any, help: str, *, unit: str = "", choices: tuple = (),
             low: float | None = None, high: float | None = None,
             low_open: bool = False, cli: bool = True) -> Any:
    return field(default=default, metadata={
        "help": help, "unit": unit, "choices": choices, "low": low, "high": high,
        "low_open": low_open, "cli": cli})


@named_fields
@dataclass(frozen=True)
class RunSettings:
    """What a closed-loop run simulates, besides the two parameter sets.

    Every field is validated on construction; :meth:`replace` returns a validated
    copy. Units are SI (m, kg, s, Hz where stated).

    Attributes
    ----------
    case : int or ControlCase
        Table 1 case (1-4) or a custom :class:`~lambda_exu.controllers.cases.ControlCase`.
    trajectory : str or Trajectory
        Reference trajectory by name (``line-0.5``, ``line-2``, ``ellipse-2``) or object.
    load : float
        Extra load mass in the plant at ``plant.extra_load.position`` [kg], unknown to
        the model (feedforward and controllers). End-effector feedback is designed
        for loads up to 0.8 kg, and its estimate is consistent to 0.7 kg (mean NEES
        over the motion 1.5-3.8; 1.7-5.0 at 0.8 kg, 7.8-16 at 0.9 kg;
        docs/ee-feedback.md, "Measured behaviour").
    measure : {"ideal", "camera", "camera-fit"}
        How E is measured for e_rms / e_max: exactly, with the emulated camera
        synchronised by the paper's 2 mm rule, or with the camera's clock fitted over
        the motion's first 20 mm (much less synchronisation error; README, section
        "Measurement emulation and scoring").
    seed : int
        Seed of the measurement noise (camera and strain-gauge bridge); the same seed
        gives a bit-identical run. The camera draws its noise frame by frame over the
        whole run, so another ``t_end`` gives the camera scores of another noise
        sample (the simulation itself is the same).
    curvature : {"off", "p", "lqr"}
        Curvature control on top of the drives (section 4 of the paper).
    Pcc : float
        P gain of the curvature controller, and the LQR's matching target [m^2/s].
    aggressiveness : float
        LQR velocity gain relative to the P controller's [-] (curvature ``"lqr"`` only).
    high_pass : float
        Corner of the curvature corrections' drift high-pass [Hz].
    x_max : (float, float) or None
        LQR's Bryson scales (|q_m|, |q_m'|); None: the feedforward's first-mode maxima
        (with a rigid feedforward, which has no curvature, those of the elastic
        feedforward of the same model and path).
    feedback : {"off", "ee", "observe"}
        End-effector feedback from the online estimate of E (encoders, gauge bridge,
        current commands), instead of curvature control; "observe" runs the estimator
        only (``run.estimate``) under any controller.
    accelerometer : bool
        An accelerometer at E (:class:`~lambda_exu.models.parameters.Accelerometer`
        defaults) feeds the estimator too (``feedback`` "ee" or "observe").
    friction : bool
        Rail friction in the plant.
    quantise : bool
        Encoder quantisation of the mover positions (the plant's encoders, whose
        readings the drives and the end-effector estimator take; False: both take
        the true positions).
    flexible : bool
        Flexible (default) or rigid plant.
    anti_windup : bool
        Conditional integration of the velocity PI while the current saturates.
    substeps : int
        Integration steps per controller sample.
    step : float or None
        Controller sample time [s]; None: ``params.drive.sample_time``.
    t_end : float or None
        End time [s]; None: the trajectory's end.
    """

    case: int | ControlCase = _setting(1, "Table 1 case", choices=tuple(CASES))
    trajectory: str | Trajectory = _setting(
        "line-0.5", "reference trajectory", choices=TRAJECTORY_NAMES)
    load: float = _setting(0.0, "extra load in the plant, unknown to the model",
                           unit="kg", low=0.0, high=10.0)
    measure: str = _setting("ideal", "how E is measured for e_rms / e_max (camera: "
                            "the paper's 2 mm synchronisation; camera-fit: the clock "
                            "fitted over the first 20 mm)",
                            choices=("ideal", "camera", "camera-fit"))
    seed: int = _setting(0, "seed of the camera and gauge noise", low=0)
    curvature: str = _setting("off", "curvature control on top of the drives",
                              choices=("off", "p", "lqr"))
    Pcc: float = _setting(PCC, "P curvature gain (and the LQR's matching target)",
                          unit="m^2/s", low=0.0, high=1e3)
    aggressiveness: float = _setting(
        LQR_AGGRESSIVENESS, "LQR velocity gain relative to the P controller's (lqr only)",
        low=0.0, high=1e3, low_open=True)
    high_pass: float = _setting(HIGH_PASS, "corner of the curvature corrections' "
                                "drift high-pass", unit="Hz", low=0.0, high=50.0,
                                low_open=True)
    x_max: tuple[float, float] | None = _setting(
        None, "LQR Bryson scales |q_m|, |q_m'| (lqr only; default the feedforward's "
        "first-mode maxima, with a rigid feedforward the elastic one's)")
    feedback: str = _setting("off", "end-effector feedback from the online estimate of "
                             "E (ee), or the estimator alone (observe)",
                             choices=("off", "ee", "observe"))
    accelerometer: bool = _setting(False, "an accelerometer at E feeds the estimator "
                                   "too (feedback ee or observe)")
    friction: bool = _setting(True, "rail friction in the plant")
    quantise: bool = _setting(True, "encoder quantisation")
    flexible: bool = _setting(True, "flexible plant (else rigid)")
    anti_windup: bool = _setting(True, "conditional integration of the velocity PI")
    substeps: int = _setting(1, "integration steps per controller sample", low=1,
                             high=100)
    step: float | None = _setting(None, "controller sample time (default: the drive's, "
                                  "params.drive.sample_time)", unit="s", low=1e-5,
                                  high=0.1)
    t_end: float | None = _setting(None, "end time (default: the trajectory's end)",
                                   unit="s", low=0.0, high=1e3, low_open=True)

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = _whole(f, _plain_setting(f.name, getattr(self, f.name)))
            object.__setattr__(self, f.name, value)
            _validate(f, value)
        if self.curvature != "off" and not self.flexible:
            raise ParameterError(f"curvature = {self.curvature!r} needs the flexible "
                                 "plant (flexible = True)")
        if self.feedback != "off" and not self.flexible:
            raise ParameterError(f"feedback = {self.feedback!r} needs the flexible plant "
                                 "(flexible = True)")
        if self.accelerometer and self.feedback == "off":
            raise ParameterError("accelerometer = True feeds the estimator: it needs "
                                 "feedback = 'ee' or 'observe', not 'off'")
        if self.feedback == "ee" and self.curvature != "off":
            raise ParameterError("feedback = 'ee' replaces curvature control (its LQR "
                                 f"damps the first mode itself): curvature = "
                                 f"{self.curvature!r}; use curvature = 'off'")
        defaults = RunSettings.__dataclass_fields__
        if self.curvature != "lqr":
            for name in ("aggressiveness", "x_max"):
                if getattr(self, name) != defaults[name].default:
                    raise ParameterError(
                        f"{name} = {getattr(self, name)!r} applies to the LQR only: "
                        f"curvature = {self.curvature!r}; use curvature = 'lqr'")
        if self.curvature == "lqr" and self.Pcc == 0:
            raise ParameterError("Pcc = 0 with curvature = 'lqr': the LQR's input weight "
                                 "is matched to the P gain, which must be > 0")
        if self.curvature == "off":
            for name in ("Pcc", "high_pass"):
                if getattr(self, name) != defaults[name].default:
                    raise ParameterError(
                        f"{name} = {getattr(self, name)!r} applies to curvature control "
                        "only: curvature = 'off'; use curvature = 'p' or 'lqr'")

    # -- construction ---------------------------------------------------------------
    @classmethod
    def _unknown(cls, names) -> str | None:
        """The message for the names that are not settings, None if all are."""
        unknown = sorted(set(names) - set(cls.__dataclass_fields__))
        if not unknown:
            return None
        return f"unknown setting(s) {unknown}; allowed: {sorted(cls.__dataclass_fields__)}"

    def sample_time(self, params: ManipulatorParameters) -> float:
        """The controllers' sample time of this run [s]: ``step``, else the model's
        ``drive.sample_time``.

        Parameters
        ----------
        params : ManipulatorParameters
            The model the run is designed on.
        """
        return params.drive.sample_time if self.step is None else float(self.step)

    def replace(self, **changes: Any) -> "RunSettings":
        """Validated copy with some fields changed.

        Parameters
        ----------
        **changes
            Fields of :class:`RunSettings` and their new values.

        Raises
        ------
        TypeError
            For a name that is not a setting (the message lists the allowed ones).
        ParameterError
            For a value outside its range or choices.
        """
        unknown = self._unknown(changes)
        if unknown:  # as Python's own for an unexpected keyword
            raise TypeError(unknown)
        if not changes:
            return self
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "RunSettings":
        """Settings from a (partial) dict as written by :meth:`to_dict`.

        Parameters
        ----------
        data : dict
            Field names and values; missing fields keep their defaults.

        Raises
        ------
        ParameterError
            For an unknown name or a bad value.
        """
        unknown = cls._unknown(data)
        if unknown:
            raise ParameterError(unknown)
        data = {k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}
        if isinstance(data.get("case"), dict):  # a custom case, as to_dict writes it
            case = dict(data["case"])
            case["gains"] = CascadeGains(**case["gains"])
            data["case"] = ControlCase(**case)
        return cls(**data)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: a Table 1 case as its number, a trajectory by name."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if isinstance(self.case, ControlCase):
            out["case"] = (self.case.number if CASES.get(self.case.number) == self.case
                           else dataclasses.asdict(self.case))
        if isinstance(self.trajectory, Trajectory):
            out["trajectory"] = self.trajectory.name
        if self.x_max is not None:
            out["x_max"] = list(self.x_max)
        return out


def check_setting(name: str, value: Any) -> None:
    """Validate one setting on its own (type, choices, range), as a spec names it.

    Parameters
    ----------
    name : str
        A field of :class:`RunSettings`.
    value : object
        Its value (a list for ``x_max``).

    Raises
    ------
    ParameterError
        For an unknown name or a bad value.
    """
    fields = RunSettings.__dataclass_fields__
    if name not in fields:
        raise ParameterError(f"unknown setting {name!r}; allowed: {sorted(fields)}")
    _validate(fields[name], _whole(fields[name], _plain_setting(name, value)))


def _plain_setting(name: str, value: Any) -> Any:
    """A setting's value as the set holds it: x_max's pair as a tuple, numpy scalars as
    Python numbers; a list or array where a scalar belongs as it is (the message
    refusing it shows it as written)."""
    return plain(value) if name == "x_max" else plain_scalar(value)


def setting_fields(cli_only: bool = False) -> list[dataclasses.Field]:
    """The fields of :class:`RunSettings` (those with a command-line option only)."""
    return [f for f in dataclasses.fields(RunSettings)
            if not cli_only or f.metadata["cli"]]


def _whole(f: dataclasses.Field, value: Any) -> Any:
    """A whole float as the integer of an integer field: ``case = 2.0`` is case 2 and
    ``seed = 2.0`` seed 2 (TOML writes them so; as floats they were recorded as 2.0),
    as a sweep keys them (:func:`~lambda_exu.experiments.sweep.canonical`)."""
    if (type(f.default) is int and isinstance(value, float) and abs(value) < 2.0**53
            and value.is_integer()):  # floats beyond 2^53 stand for no one integer
        return int(value)
    return value


def _validate(f: dataclasses.Field, value: Any) -> None:
    meta, name = f.metadata, f.name
    if name == "case" and isinstance(value, ControlCase):
        return
    if name == "trajectory" and isinstance(value, Trajectory):
        return
    if value is None and f.default is None:
        return
    if name == "x_max":
        ok = (isinstance(value, tuple) and len(value) == 2
              and all(is_real(v) and math.isfinite(v) and v > 0 for v in value))
        if not ok:
            raise ParameterError(f"x_max = {value!r} must be two finite values > 0 "
                                 "(|q_m|, |q_m'|)")
        return
    kind = type(f.default) if f.default is not None else float
    if kind is bool:
        if not isinstance(value, bool):
            raise ParameterError(f"{name} = {value!r} must be true or false")
        return
    if meta["choices"]:
        if value not in meta["choices"] or isinstance(value, bool):
            raise ParameterError(f"{name} = {value!r}; allowed: "
                                 + ", ".join(repr(c) for c in meta["choices"]))
        return
    if kind is int:
        if not is_int(value):
            raise ParameterError(f"{name} = {value!r} must be an integer, not "
                                 f"{type(value).__name__}")
    elif not is_real(value):
        raise ParameterError(f"{name} = {value!r} must be a number, not "
                             f"{type(value).__name__}")
    lo, hi, lo_open = meta["low"], meta["high"], meta["low_open"]
    lo = -math.inf if lo is None else lo
    hi = math.inf if hi is None else hi
    if math.isnan(value) or value > hi or value < lo or (lo_open and value == lo):
        unit = f" {meta['unit']}" if meta["unit"] else ""
        raise ParameterError(f"{name} = {value!r}{unit} is outside the allowed range "
                             f"{'(' if lo_open else '['}{lo:g}, {hi:g}"
                             f"{')' if math.isinf(hi) else ']'}")
