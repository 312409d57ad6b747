"""Parameter sets of the reference lambda manipulator.

This module is the single place where the physical numbers of the reference rig live
(see ``docs/parameters.md``). Every other module receives a
:class:`ManipulatorParameters` instance; override values with
:func:`dataclasses.replace` or :meth:`ManipulatorParameters.from_dict`.

All values are SI (m, kg, s, N, A, V, Pa); angles in rad.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any

from .._checks import is_int, is_real, named_fields, plain, plain_fields
from ..exceptions import ParameterError
from ..storage import from_json, to_json

__all__ = ['LongLink', 'ShortLink', 'Rails', 'EndEffector', 'ExtraLoad', 'StrainGauge',
           'Accelerometer', 'Camera', 'Drive', 'Friction', 'Reduction',
           'ManipulatorParameters', 'STANDARD_GRAVITY']

#: standard acceleration of gravity [m/s^2] (the "g" of sensor data sheets)
STANDARD_GRAVITY = 9.80665


def check_range(owner: str, name: str, value: float, low: float = 0.0,
                high: float = math.inf, low_open: bool = True,
                high_open: bool = True, why: str = "") -> None:
    """Raise :class:`ParameterError` naming ``owner.name`` when ``value`` is not a number
    or outside the range (the validation of every parameter and settings set);
    ``why`` says where a bound comes from (another field)."""
    if not is_real(value):
        raise ParameterError(f"{owner}.{name} = {value!r} must be a number, not "
                             f"{type(value).__name__}")
    ok = not math.isnan(value) and \
        (value > low if low_open else value >= low) and \
        (value < high if high_open else value <= high)
    if not ok:
        lb = "(" if low_open else "["
        hb = ")" if high_open else "]"
        raise ParameterError(f"{owner}.{name} = {value!r} is outside the allowed range "
                             f"{lb}{low:g}, {high:g}{hb}" + (f" ({why})" if why else ""))


def _check_point(owner: str, name: str, value: Any) -> None:
    """A plane point (x, y) [m]: two finite numbers."""
    ok = isinstance(value, (tuple, list)) and len(value) == 2 and all(
        is_real(c) and math.isfinite(c)
        for c in value)
    if not ok:
        raise ParameterError(f"{owner}.{name} = {value!r} must be a point (x, y): two "
                             "finite numbers [m]")


def _check_int(owner: str, name: str, value: int, low: int) -> None:
    if not is_int(value) or value < low:
        raise ParameterError(f"{owner}.{name} = {value!r} must be an integer >= {low}")


class _Group:
    """What every parameter group has besides its fields."""

    __slots__ = ()

    def replace(self, **fields: Any) -> Any:
        """Validated copy with some fields changed, e.g. ``p.rails.replace(stroke=0.2)``
        (then ``p.replace(rails=...)``; :meth:`ManipulatorParameters.updated` changes
        fields of several groups from a dict).

        Raises
        ------
        TypeError
            For a name that is not a field (the message lists them).
        ParameterError
            For a value outside its range.
        """
        return dataclasses.replace(self, **fields)


@named_fields
@dataclass(frozen=True)
class LongLink(_Group):
    """Flexible aluminium flat bar from the P1 joint through J to the end-effector E.

    Attributes
    ----------
    length : float
        Distance P1 -> E along the link axis [m].
    joint_position : float
        Distance P1 -> J along the link axis [m]; must lie in (0, length).
    youngs_modulus : float
        [Pa].
    poissons_ratio : float
        [-], in [0, 0.5).
    density : float
        [kg/m^3].
    thickness : float
        In-plane (bending) thickness [m].
    height : float
        Out-of-plane height (z) [m].
    n_length, n_thickness, n_height : int
        Hexahedral elements along the length, thickness and height.
    damping_ratio : float
        Modal damping ratio of the first mode with movers locked at ``damping_pose``;
        realised as stiffness-proportional damping [-].
    damping_pose : tuple of float
        End-effector position (x, y) [m] at which ``damping_ratio`` is met.
    """

    length: float = 1.0
    joint_position: float = 0.6
    youngs_modulus: float = 70e9
    poissons_ratio: float = 0.33
    density: float = 2700.0
    thickness: float = 0.004
    height: float = 0.040
    n_length: int = 100
    n_thickness: int = 2
    n_height: int = 4
    damping_ratio: float = 0.005
    damping_pose: tuple[float, float] = (-0.6, -0.5)

    def __post_init__(self) -> None:
        plain_fields(self)
        o = "LongLink"
        for n in ("length", "youngs_modulus", "density", "thickness", "height"):
            check_range(o, n, getattr(self, n))
        check_range(o, "joint_position", self.joint_position, 0.0, self.length)
        check_range(o, "poissons_ratio", self.poissons_ratio, 0.0, 0.5, low_open=False)
        check_range(o, "damping_ratio", self.damping_ratio, 0.0, 1.0, low_open=False)
        _check_point(o, "damping_pose", self.damping_pose)
        _check_int(o, "n_length", self.n_length, 2)
        _check_int(o, "n_thickness", self.n_thickness, 1)
        _check_int(o, "n_height", self.n_height, 2)
        if self.n_height % 2:
            raise ParameterError(f"LongLink.n_height = {self.n_height} must be even so that "
                             "the mid-plane z = 0 carries nodes")
        for n, pos in (("joint_position", self.joint_position), ("length", self.length)):
            cells = pos / self.length * self.n_length
            if abs(cells - round(cells)) > 1e-9:
                raise ParameterError(f"LongLink.{n} = {pos} does not fall on a mesh node "
                                 f"(n_length = {self.n_length})")

    @property
    def mass(self) -> float:
        """Mass of the bar [kg]."""
        return self.density * self.length * self.thickness * self.height

    @property
    def bending_stiffness(self) -> float:
        """In-plane bending stiffness E I_z [N m^2]."""
        return self.youngs_modulus * self.height * self.thickness**3 / 12.0


@named_fields
@dataclass(frozen=True)
class ShortLink(_Group):
    """Rigid short link from the mover-2 joint P2 to J (uniform slender bar).

    Attributes
    ----------
    length : float
        Joint-to-joint distance [m].
    mass : float
        [kg].
    """

    length: float = 0.375
    mass: float = 0.25

    def __post_init__(self) -> None:
        plain_fields(self)
        check_range("ShortLink", "length", self.length)
        check_range("ShortLink", "mass", self.mass)

    @property
    def inertia(self) -> float:
        """Moment of inertia about the centre of mass, z axis [kg m^2]."""
        return self.mass * self.length**2 / 12.0


@named_fields
@dataclass(frozen=True)
class Rails(_Group):
    """Two parallel linear drives on the x axis (y = 0).

    Attributes
    ----------
    center1 : float
        x of the centre of drive 1; P1 = (center1 - s1, 0) [m].
    center2 : float
        x of the centre of drive 2; P2 = (center2 + s2, 0) [m].
    stroke : float
        Half stroke: s1, s2 in [-stroke, stroke] [m].
    mover_mass : float
        Mass of each mover [kg].
    """

    center1: float = 0.30
    center2: float = -0.59
    stroke: float = 0.3
    mover_mass: float = 3.0

    def __post_init__(self) -> None:
        plain_fields(self)
        check_range("Rails", "stroke", self.stroke)
        check_range("Rails", "mover_mass", self.mover_mass)
        if not self.center1 > self.center2:
            raise ParameterError(f"Rails.center1 = {self.center1} must be greater than "
                             f"Rails.center2 = {self.center2} (drive 1 right of drive 2)")


@named_fields
@dataclass(frozen=True)
class EndEffector(_Group):
    """End-effector point mass at E with two tracking markers on the link axis.

    Attributes
    ----------
    mass : float
        [kg].
    marker_spacing : float
        Distance between the two markers, centred on E [m].
    """

    mass: float = 0.25
    marker_spacing: float = 0.040

    def __post_init__(self) -> None:
        plain_fields(self)
        check_range("EndEffector", "mass", self.mass, low_open=False)
        check_range("EndEffector", "marker_spacing", self.marker_spacing)


@named_fields
@dataclass(frozen=True)
class ExtraLoad(_Group):
    """Uncertain load of the paper's section 4.2 (never in the design models).

    Attributes
    ----------
    mass : float
        The paper's load [kg], the default where a load is asked for without a mass
        (``build_model(load=True)``, the reproduction's loaded runs); a closed-loop
        run's load is ``RunSettings.load`` (0 by default), and no model is built
        with a load unless asked.
    position : float
        Distance from P1 along the link [m].
    """

    mass: float = 0.4
    position: float = 0.98

    def __post_init__(self) -> None:
        plain_fields(self)
        check_range("ExtraLoad", "mass", self.mass, low_open=False)
        check_range("ExtraLoad", "position", self.position)


@named_fields
@dataclass(frozen=True)
class StrainGauge(_Group):
    """Full Wheatstone bridge on both faces of the long link.

    Attributes
    ----------
    position : float
        Distance from P1 along the link [m].
    distance : float
        |d_n|, distance of the gauges from the neutral axis [m].
    gauge_factor : float
        k [-].
    excitation : float
        Bridge input voltage U_i [V].
    amplifier_gain : float
        [-].
    noise_rms : float
        Amplifier output noise [V rms].
    adc_resolution : float
        Quantisation step of the amplified signal [V].
    drift_rate : float
        Slow offset drift of the amplified signal [V/s] (after zeroing).
    calibration_strain : float
        Equivalent strain of the additive (shunt) calibration signal [-].
    """

    position: float = 0.5
    distance: float = 0.002
    gauge_factor: float = 2.0
    excitation: float = 5.0
    amplifier_gain: float = 1000.0
    noise_rms: float = 1e-3
    adc_resolution: float = 10.0 / 2**15
    drift_rate: float = 2e-3
    calibration_strain: float = 5e-4

    def __post_init__(self) -> None:
        plain_fields(self)
        for n in ("position", "distance", "gauge_factor", "excitation", "amplifier_gain",
                  "adc_resolution"):
            check_range("StrainGauge", n, getattr(self, n))
        check_range("StrainGauge", "noise_rms", self.noise_rms, low_open=False)
        check_range("StrainGauge", "drift_rate", self.drift_rate, -math.inf, math.inf)
        check_range("StrainGauge", "calibration_strain", self.calibration_strain)


@named_fields
@dataclass(frozen=True)
class Accelerometer(_Group):
    """Two-axis MEMS accelerometer at the end-effector E (optional sensor).

    The axes are fixed to the E cross-section of the long link: x along the link axis
    (from P1 towards E), y perpendicular to it, counter-clockwise in the plane. The
    sensor measures the acceleration of E in these axes, ``R(phi_E)^T a_E`` with
    ``phi_E`` the section's angle (``Model.end_effector_angle``). Gravity acts normal
    to the plane and has no component on these axes.

    Not a group of :class:`ManipulatorParameters`: pass it to
    :class:`~lambda_exu.models.sensors.AccelerometerSensor` directly.

    Attributes
    ----------
    noise_density : float
        White output noise, one-sided amplitude spectral density [m/s^2/sqrt(Hz)];
        the default (1e-3, about 100 ug/sqrt(Hz)) is a typical MEMS value.
    bias_std : float
        Standard deviation of the bias per axis after power-up [m/s^2].
    bias_walk : float
        Bias random walk: the bias drifts by ``bias_walk * sqrt(T)`` (standard
        deviation per axis) in a time T [m/s^2/sqrt(s)].
    bandwidth : float
        Corner frequency of the first-order low-pass of the sensor output [Hz].
    adc_resolution : float
        Quantisation step of the output [m/s^2]; 0 means no quantisation. The default
        is a 16-bit converter over a 16 g span (+-8 g).
    """

    noise_density: float = 1e-3
    bias_std: float = 0.02
    bias_walk: float = 1e-3
    bandwidth: float = 500.0
    adc_resolution: float = 16 * STANDARD_GRAVITY / 2**16

    def __post_init__(self) -> None:
        plain_fields(self)
        for n in ("noise_density", "bias_std", "bias_walk", "adc_resolution"):
            check_range("Accelerometer", n, getattr(self, n), low_open=False)
        check_range("Accelerometer", "bandwidth", self.bandwidth)

    @property
    def time_constant(self) -> float:
        """Time constant of the output low-pass, 1 / (2 pi bandwidth) [s]."""
        return 1.0 / (2.0 * math.pi * self.bandwidth)

    def noise_std(self, h: float) -> float:
        """White output noise per sample and axis at the sample time ``h`` [s]: the
        density over the band up to the Nyquist frequency, noise_density
        sqrt(1 / (2 h)) [m/s^2]."""
        return self.noise_density * math.sqrt(1.0 / (2.0 * h))


@named_fields
@dataclass(frozen=True)
class Camera(_Group):
    """Video tracking of the two end-effector markers (camera above the plane).

    Attributes
    ----------
    fps_line, fps_ellipse : float
        Frame rates for line and ellipse trajectories [1/s].
    exposure : float
        Exposure time; positions are averaged over it [s].
    pixel_size : float
        Size of one pixel in the plane [m].
    centroid_noise : float
        Marker centroid noise [pixel rms].
    rotation : float
        Rotation of the camera frame against the inertial frame [rad] (unknown to
        the evaluation, found by the calibration).
    """

    fps_line: float = 100.0
    fps_ellipse: float = 70.0
    exposure: float = 3.5e-3
    pixel_size: float = 0.33e-3
    centroid_noise: float = 0.1
    rotation: float = 0.02

    def __post_init__(self) -> None:
        plain_fields(self)
        for n in ("fps_line", "fps_ellipse", "pixel_size"):
            check_range("Camera", n, getattr(self, n))
        fps = max(self.fps_line, self.fps_ellipse)
        check_range("Camera", "exposure", self.exposure, 0.0, 1.0 / fps, low_open=False,
                    why=f"at most a frame at the faster rate, {fps:g} fps")
        check_range("Camera", "centroid_noise", self.centroid_noise, low_open=False)
        check_range("Camera", "rotation", self.rotation, -math.pi, math.pi)


@named_fields
@dataclass(frozen=True)
class Drive(_Group):
    """Linear direct drive of one mover.

    Attributes
    ----------
    force_constant : float
        k_F, force per current [N/A].
    current_limit : float
        |i| <= current_limit [A].
    current_time_constant : float
        First-order current loop lag [s]; 0 means ideal.
    sample_time : float
        Controller sample time (zero-order hold) [s].
    encoder_resolution : float
        Position quantisation [m].
    """

    force_constant: float = 60.0
    current_limit: float = 15.0
    current_time_constant: float = 0.5e-3
    sample_time: float = 1e-3
    encoder_resolution: float = 1e-6

    def __post_init__(self) -> None:
        plain_fields(self)
        for n in ("force_constant", "current_limit", "sample_time"):
            check_range("Drive", n, getattr(self, n))
        check_range("Drive", "current_time_constant", self.current_time_constant,
               low_open=False)
        check_range("Drive", "encoder_resolution", self.encoder_resolution, low_open=False)


@named_fields
@dataclass(frozen=True)
class Friction(_Group):
    """Stribeck rail friction F(v) = [Fc + (Fs - Fc) exp(-(v/vs)^2)] sgn(v) + dv v.

    Attributes
    ----------
    coulomb : float
        F_c [N].
    static : float
        F_s >= F_c [N].
    stribeck_velocity : float
        v_s [m/s].
    viscous : float
        d_v [N s/m].
    regularisation : float
        sgn(v) ~ tanh(v / regularisation) [m/s].
    identified_fraction : float
        The compensation uses the plant values scaled by this factor [-].
    """

    coulomb: float = 10.0
    static: float = 15.0
    stribeck_velocity: float = 0.02
    viscous: float = 15.0
    regularisation: float = 1e-4
    identified_fraction: float = 0.9

    def __post_init__(self) -> None:
        plain_fields(self)
        o = "Friction"
        check_range(o, "coulomb", self.coulomb, low_open=False)
        check_range(o, "static", self.static, self.coulomb, low_open=False,
                    why=f"static friction is at least coulomb = {self.coulomb:g} N")
        check_range(o, "stribeck_velocity", self.stribeck_velocity)
        check_range(o, "viscous", self.viscous, low_open=False)
        check_range(o, "regularisation", self.regularisation)
        check_range(o, "identified_fraction", self.identified_fraction, 0.0, 2.0)


@named_fields
@dataclass(frozen=True)
class Reduction(_Group):
    """Settings of the Craig-Bampton + Gramian reduction of the long link.

    Attributes
    ----------
    n_elastic : int
        Elastic coordinates kept after the Gramian stage (the paper: 6).
    n_fixed_interface : int
        In-plane fixed-interface normal modes of the Craig-Bampton stage.
    f_max : float
        Upper end of the frequency band of the Gramians [Hz].
    n_quadrature : int
        Quadrature points of the frequency-limited Gramians.
    """

    n_elastic: int = 6
    n_fixed_interface: int = 14
    f_max: float = 200.0
    n_quadrature: int = 400

    def __post_init__(self) -> None:
        plain_fields(self)
        _check_int("Reduction", "n_elastic", self.n_elastic, 1)
        _check_int("Reduction", "n_fixed_interface", self.n_fixed_interface, 0)
        check_range("Reduction", "f_max", self.f_max)
        _check_int("Reduction", "n_quadrature", self.n_quadrature, 10)


@named_fields
@dataclass(frozen=True)
class ManipulatorParameters:
    """Complete parameter set of the lambda manipulator (reference rig by default)."""

    long_link: LongLink = field(default_factory=LongLink)
    short_link: ShortLink = field(default_factory=ShortLink)
    rails: Rails = field(default_factory=Rails)
    end_effector: EndEffector = field(default_factory=EndEffector)
    extra_load: ExtraLoad = field(default_factory=ExtraLoad)
    gauge: StrainGauge = field(default_factory=StrainGauge)
    camera: Camera = field(default_factory=Camera)
    drive: Drive = field(default_factory=Drive)
    friction: Friction = field(default_factory=Friction)
    reduction: Reduction = field(default_factory=Reduction)

    def __post_init__(self) -> None:
        plain_fields(self)
        for f in dataclasses.fields(ManipulatorParameters):  # a subclass's own defaults
            value, group = getattr(self, f.name), f.default_factory  # and fields aside
            if not isinstance(value, group):  # a dict here failed later, on an attribute
                raise TypeError(
                    f"ManipulatorParameters.{f.name} must be {group.__name__} (e.g. "
                    f"{f.name}={group.__name__}(...)), not {type(value).__name__}; a "
                    f"dict of fields goes to updated({{{f.name!r}: {{...}}}})")
        ll, sl, rails = self.long_link, self.short_link, self.rails
        if not sl.length < ll.joint_position:
            raise ParameterError(
                f"ShortLink.length = {sl.length} must be shorter than "
                f"LongLink.joint_position = {ll.joint_position}: the working assembly "
                "mode needs the toggle d_rev = sqrt(a^2 - b^2)")
        # mover distance d = center1 - center2 - (s1 + s2) must meet |a - b| < d < a + b
        d_lo = rails.center1 - rails.center2 - 2 * rails.stroke
        d_hi = rails.center1 - rails.center2 + 2 * rails.stroke
        lo, hi = ll.joint_position - sl.length, ll.joint_position + sl.length
        if d_hi <= lo or d_lo >= hi:
            raise ParameterError(
                f"ShortLink.length = {sl.length} cannot close the loop: mover distances "
                f"[{d_lo:g}, {d_hi:g}] m lie outside the closable range ({lo:g}, {hi:g}) m")
        check_range("StrainGauge", "position", self.gauge.position, 0.0, ll.length)
        check_range("ExtraLoad", "position", self.extra_load.position, 0.0, ll.length,
               high_open=False)
        check_range("StrainGauge", "distance", self.gauge.distance, 0.0, ll.thickness / 2,
               high_open=False)
        from .kinematics import inverse  # closed form; a module beside this one

        try:  # the pose the damping and the gain schedule's masses are taken at
            inverse(self, ll.damping_pose)
        except ParameterError as err:  # otherwise named as an E far from this field
            raise ParameterError(f"LongLink.damping_pose = {ll.damping_pose}: {err}; "
                                 "move it with the geometry (both in one parameter file "
                                 "or updated() call)") from None

    # -- serialisation -------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-serialisable)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ManipulatorParameters":
        """Build from a (possibly partial) nested dict; missing entries keep defaults.

        Parameters
        ----------
        data : dict
            ``{group: {field: value}}`` as written by :meth:`to_dict`.

        Raises
        ------
        ParameterError
            For an unknown group or field name, a group that is not a table, or a value
            outside its range.
        """
        return cls().updated(data)

    def updated(self, data: dict[str, Any]) -> "ManipulatorParameters":
        """Copy with the fields of a partial nested dict ``{group: {field: value}}``
        replaced; every other value is kept.

        Parameters
        ----------
        data : dict
            Overrides, e.g. ``{"long_link": {"youngs_modulus": 73.5e9}}``.

        Raises
        ------
        ParameterError
            For an unknown group or field name, a group that is not a table, or a value
            outside its range.
        """
        if not isinstance(data, dict):
            raise ParameterError(f"parameters must be a table of groups "
                                 f"{{group: {{field: value}}}}, not {type(data).__name__}")
        kwargs = {}
        groups = {f.name: f for f in dataclasses.fields(self)}
        for group, values in data.items():
            if group not in groups:
                raise ParameterError(f"unknown parameter group {group!r}; allowed: "
                                     f"{sorted(groups)}")
            if not isinstance(values, dict):
                raise ParameterError(f"parameter group {group!r} must be a table of "
                                     f"fields, not {type(values).__name__} {values!r}")
            current = getattr(self, group)
            names = {f.name for f in dataclasses.fields(current)}
            unknown = set(values) - names
            if unknown:
                raise ParameterError(f"unknown field(s) {sorted(unknown)} in group "
                                     f"{group!r}; allowed: {sorted(names)}")
            vals = {k: plain(v) for k, v in values.items()}
            kwargs[group] = dataclasses.replace(current, **vals)
        return dataclasses.replace(self, **kwargs)

    def difference(self, other: "ManipulatorParameters") -> dict[str, list]:
        """Fields that differ from ``other``: ``{"group.field": [self, other]}``.

        Parameters
        ----------
        other : ManipulatorParameters
            The set to compare with.
        """
        a, b = self.to_dict(), other.to_dict()
        return {f"{g}.{k}": [a[g][k], b[g][k]] for g in a for k in a[g]
                if a[g][k] != b[g][k]}

    def to_json(self, **kwargs: Any) -> str:
        """JSON text of :meth:`to_dict`, as :func:`~lambda_exu.storage.to_json` writes
        it (strict: a value that is not finite as a string).

        Parameters
        ----------
        **kwargs
            Passed to :func:`json.dumps` (e.g. ``indent``, ``sort_keys``), except
            ``allow_nan``.
        """
        return to_json(self.to_dict(), **kwargs)

    @classmethod
    def from_json(cls, text: str) -> "ManipulatorParameters":
        """Inverse of :meth:`to_json` (partial JSON allowed, as for :meth:`from_dict`).

        Parameters
        ----------
        text : str
            JSON of ``{group: {field: value}}``.

        Raises
        ------
        ParameterError
            Text that is not JSON, or what :meth:`from_dict` refuses.
        """
        try:
            data = from_json(text)
        except json.JSONDecodeError as err:
            hint = "" if str(text).lstrip().startswith(("{", "[")) else \
                " (from_json takes JSON text; for a file pass Path(name).read_text())"
            raise ParameterError(f"parameters are not valid JSON: {err}{hint}") from None
        return cls.from_dict(data)

    def replace(self, **groups: Any) -> "ManipulatorParameters":
        """Copy with whole groups replaced, e.g. ``p.replace(rails=Rails(stroke=0.2))``.

        Parameters
        ----------
        **groups
            Parameter groups by name (``long_link``, ``rails``, ...); :meth:`updated` changes single fields.

        Raises
        ------
        TypeError
            For a name that is not a group, or a group of another type (a dict: use
            :meth:`updated`).
        """
        return dataclasses.replace(self, **groups)
