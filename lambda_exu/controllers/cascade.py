"""Discrete cascade drive controller of one mover (section 2.3, Fig. 2 of the paper).

Per sample (zero-order hold, sample time h):

    s_meas = encoder(s)                        quantised position
    v_hat  = low-pass((s_meas - s_prev) / h)    velocity the way a drive estimates it
    v_ff^  = the same estimator applied to s_ff velocity feedforward with the same lag
    v_cmd  = v_ff^ + Pp (s_ff - s_meas)         P position loop
    i_cmd  = i_ff + i_fc + Pv e_v + Iv int(e_v) PI velocity loop, e_v = v_cmd - v_hat

The estimator lags the true velocity by about h/2 + its filter time constant (1.5 ms);
feeding the reference velocity through the same estimator keeps that lag out of e_v
(otherwise the PI loop fights the feedforward during accelerations).
    i_cmd  clipped to the current limit; the integrator stops while the output is
           saturated in the direction of the error (conditional anti-windup)

The user-function hot path is scalar Python with no allocations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .._checks import named_fields, plain_fields
from ..models.parameters import Drive, check_range

__all__ = ["CascadeGains", "CurrentLoop", "DriveController", "VELOCITY_FILTER_TAU"]

#: time constant of the velocity-estimate low-pass [s] (160 Hz, well above the
#: velocity loop, well below the 500 Hz Nyquist frequency of 1 ms sampling)
VELOCITY_FILTER_TAU = 1e-3


@named_fields
@dataclass(frozen=True)
class CascadeGains:
    """Gains of the cascade.

    Attributes
    ----------
    Pp : float
        Position loop gain [1/s] (the paper writes "Hz").
    Pv : float
        Velocity loop proportional gain [A s/m].
    Iv : float
        Velocity loop integral gain [A/m].
    """

    Pp: float
    Pv: float
    Iv: float

    def __post_init__(self) -> None:
        plain_fields(self)
        for name in ("Pp", "Pv", "Iv"):
            check_range("CascadeGains", name, getattr(self, name), low_open=False)


class CurrentLoop:
    """First-order current loop (time constant ``tau``; 0 = ideal), exact over a step
    with a held command: returns the mean current over the step."""

    def __init__(self, tau: float, h: float) -> None:
        self.i = 0.0
        if tau > 0:
            self._decay = math.exp(-h / tau)
            self._mean = tau / h * (1.0 - self._decay)
        else:
            self._decay = self._mean = 0.0

    def step(self, i_cmd: float) -> float:
        i0 = self.i
        self.i = i_cmd + (i0 - i_cmd) * self._decay
        return i_cmd + (i0 - i_cmd) * self._mean


class DriveController:
    """Cascade controller plus current loop of one drive.

    Parameters
    ----------
    drive : Drive
        Force constant, current limit and loop, encoder resolution.
    h : float
        Sample time [s].
    s0 : float
        Initial position [m] (the drive starts at rest there).
    quantise : bool
        Apply the encoder's resolution (the motor's: the encoder is the plant's).
    anti_windup : bool
        Conditional integration while saturated (off only for demonstrations).
    motor : Drive, optional
        The motor, amplifier and encoder as they are (the plant's): their force
        constant turns the current into force, their current loop lags the command,
        the amplifier clips the command at its own current limit (the controller
        clips at ``drive``'s and winds up beyond a lower one, as it would on the rig)
        and the encoder quantises the position with its own resolution. Default
        ``drive``, the data the controller is designed with.
    """

    def __init__(self, drive: Drive, h: float, s0: float, quantise: bool = True,
                 anti_windup: bool = True, motor: Drive | None = None) -> None:
        motor = drive if motor is None else motor
        self.anti_windup = anti_windup
        self.h = h
        self.limit = drive.current_limit
        self.amplifier_limit = motor.current_limit
        self.kF = motor.force_constant
        # the force the controller believes it applies (its drive data, the command):
        # an estimator's input; the motor's own while the two are the same
        self._believed = None if motor == drive else \
            (drive.force_constant, CurrentLoop(drive.current_time_constant, h))
        self.believed_force = 0.0
        self.q = motor.encoder_resolution if quantise else 0.0
        self.a = h / (VELOCITY_FILTER_TAU + h)
        self.current = CurrentLoop(motor.current_time_constant, h)
        self.s_prev = self.measure(s0)
        self.v_hat = 0.0
        self.r_prev = s0
        self.v_ref_hat = 0.0
        self.integral = 0.0
        self.saturated_steps = 0
        self.amplifier_clipped_steps = 0
        self.i_cmd = 0.0

    def measure(self, s: float) -> float:
        """The encoder's reading of position ``s`` [m]: rounded to its resolution
        (``s`` itself without quantisation); a reading is its own reading."""
        return round(s / self.q) * self.q if self.q > 0 else s

    def update(self, s: float, s_ref: float, i_ff: float, gains: CascadeGains) -> float:
        """One sample: returns the mover force over the next step [N]."""
        return self.step(s, s_ref, i_ff, gains.Pp, gains.Pv, gains.Iv)

    def step(self, s: float, s_ref: float, i_ff: float, Pp: float, Pv: float,
             Iv: float) -> float:
        """:meth:`update` with the gains as plain floats (the per-sample hot path):
        position s, reference s_ref [m], current feedforward i_ff [A], gains Pp [1/s],
        Pv [A s/m], Iv [A/m]; returns the mover force over the next step [N]."""
        sm = self.measure(s)
        self.v_hat += self.a * ((sm - self.s_prev) / self.h - self.v_hat)
        self.s_prev = sm
        self.v_ref_hat += self.a * ((s_ref - self.r_prev) / self.h - self.v_ref_hat)
        self.r_prev = s_ref
        e_v = self.v_ref_hat + Pp * (s_ref - sm) - self.v_hat
        i_u = i_ff + Pv * e_v + Iv * (self.integral + self.h * e_v)
        if abs(i_u) > self.limit:
            self.saturated_steps += 1
            if not self.anti_windup or i_u * e_v < 0:  # error pulls out: integrate
                self.integral += self.h * e_v
            i_cmd = math.copysign(self.limit, i_u)
        else:
            self.integral += self.h * e_v
            i_cmd = i_u
        self.i_cmd = i_cmd
        if self._believed is not None:
            kF, loop = self._believed
            self.believed_force = kF * loop.step(i_cmd)
        if abs(i_cmd) > self.amplifier_limit:  # a plant amplifier weaker than the model's
            self.amplifier_clipped_steps += 1
            i_cmd = math.copysign(self.amplifier_limit, i_cmd)
        force = self.kF * self.current.step(i_cmd)
        if self._believed is None:
            self.believed_force = force
        return force
