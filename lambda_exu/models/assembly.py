"""Assembly of the lambda manipulator as an Exudyn multibody model.

Planar model inside Exudyn's 3D code:

- movers: ``NodePoint2D`` mass points; y held by a coordinate constraint, x is the drive
  coordinate (mover 1: x1 = -s1, mover 2: x2 = s2 relative to the rail centres);
- long link: ``ObjectFFRFreducedOrder`` (reduced basis of :mod:`.reduction`), frame at P1;
  with ``node_type="planar"`` a ``RotationRxyz`` frame node whose z, phi_x, phi_y are
  held by coordinate constraints, with ``"3d"`` Euler parameters and a generic planar
  joint; ``flexible=False`` replaces it by a rigid body of the same mass properties;
- short link: ``RigidBody2D``; revolute joints ``RevoluteJoint2D`` at P1, P2 and J (only
  the in-plane constraints, no redundant 3D joint equations);
- end-effector mass inside the FE mass matrix (E section); optional extra load the same
  way at its position.

Joint markers: every mode of the reduced basis keeps each interface section (P1, J, E)
rigid to round-off and P1 has no modal motion, so the section's centre node moves
exactly as the section's mean: ``RevoluteJoint2D`` gets a single-node
``MarkerSuperElementPosition`` there (``joint_markers="centre"``, the default), which
costs no rotations, angular velocities or rotation Jacobians on every residual; the
15-node ``MarkerSuperElementRigid`` of the whole section (``"section"``) is the
reference formulation it is checked against (``tests/test_speed_equivalence.py``).

Actuation ``"position"`` prescribes s(t) through the offsets of the mover constraints,
updated once per step by a pre-step user function; ``"force"`` applies mover forces
that a Python callback sets once per step (zero-order hold, the controller hook).
"""

from __future__ import annotations

import math
import numbers
import weakref
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

from ..exceptions import ParameterError
from ..exudyn_module import exu  # first: it chooses the compiled module  # isort: skip
import exudyn.itemInterface as eii
import numpy as np
from exudyn.FEM import ObjectFFRFreducedOrderInterface
from threadpoolctl import threadpool_limits

from . import kinematics
from .fe import rigid_link_inertia
from .friction import stribeck_scalar, symbolic_stribeck
from .parameters import Friction, ManipulatorParameters, check_range
from .reduction import INTERFACES, ReducedLink, reduce_link

__all__ = ["Model", "build_model", "section_centre", "section_rotation_row",
           "stiffness_damping", "symbolic_value"]

MoverMotionFn = Callable[[float], "tuple[float, float]"]
ForceCallback = Callable[["Model", float], "tuple[float, float]"]

_ACCELERATION = exu.OutputVariableType.Acceleration
_ROTATION = exu.OutputVariableType.Rotation
_COORDINATES = exu.OutputVariableType.Coordinates


@dataclass
class Model:
    """Handles of an assembled manipulator model.

    Attributes
    ----------
    SC, mbs : exudyn SystemContainer and MainSystem
    params : ManipulatorParameters
    reduced : ReducedLink or None
        None for the rigid long link.
    actuation : str
        ``"position"`` or ``"force"``.
    mover_nodes : tuple
        Node indices of mover 1 and 2.
    mover_constraints : tuple
        Drive constraints (position actuation), else empty.
    mover_loads : tuple
        Coordinate loads (force actuation), else empty.
    frame_node, modal_node, long_link : node/object indices of the long link
    short_link_node, short_link : node/object indices of the short link
    markers : dict
        Named markers (``"E"``, ``"J"``, ``"P1"``, ``"marker1"``, ``"marker2"`` ...).
    sensors : dict
        Named sensors storing their data internally.
    stiffness_damping : float
        Stiffness-proportional damping factor beta of the elastic coordinates [s].
    load_mass : float
        Extra load mass in this model [kg].
    """

    SC: exu.SystemContainer
    mbs: exu.MainSystem
    params: ManipulatorParameters
    reduced: ReducedLink | None
    actuation: str
    mover_nodes: tuple
    frame_node: int
    long_link: int
    short_link_node: int
    short_link: int
    modal_node: int | None = None
    mover_constraints: tuple = ()
    mover_loads: tuple = ()
    markers: dict = field(default_factory=dict)
    sensors: dict = field(default_factory=dict)
    stiffness_damping: float = 0.0
    load_mass: float = 0.0
    initial_s: tuple = (0.0, 0.0)
    mover_indices: tuple = ()
    """Global ODE2 indices of the drive coordinates (x of each mover)."""
    modal_indices: np.ndarray | None = None
    """Global ODE2 indices of the elastic coordinates (None for a rigid link)."""
    modal_selection: slice | np.ndarray | None = None
    """``modal_indices`` as a slice where they are contiguous (they are: one node's
    coordinates): a view, whose curvature costs a controller sample 0.9 us instead of
    3.3 us for the indexed copy and the matrix product."""
    mover_force_values: tuple = ()
    """``exudyn.symbolic.Real`` values of the mover loads (force actuation), set by
    :meth:`set_mover_forces`."""
    user_functions: list = field(default_factory=list)
    """Symbolic user functions of the model: their expression trees must live as long
    as the model."""
    end_effector_nodes: np.ndarray | None = None
    """Mesh nodes of the long link whose mean is the ``"E"`` marker (the E section's
    centre node, or the whole section with ``joint_markers="section"``); None for a
    rigid link."""
    end_effector_rotation_row: np.ndarray | None = None
    """Linearised rotation of the E section against the link's frame per elastic
    coordinate [rad per coordinate] (:func:`section_rotation_row`); None for a rigid
    link."""

    @property
    def n_modes(self) -> int:
        return 0 if self.reduced is None else self.reduced.n_modes

    def set_mover_forces(self, F1: float, F2: float) -> None:
        """Set the mover forces (force actuation only).

        Parameters
        ----------
        F1, F2 : float
            Forces along s1 and s2 [N].
        """
        # the loads read these symbolic values in C++: a quarter of the cost of
        # SetLoadParameter, which the controller calls twice per sample
        self.mover_force_values[0].SetValue(-F1)
        self.mover_force_values[1].SetValue(F2)

    def mover_positions(self) -> tuple[float, float]:
        """Current (s1, s2) [m] as plain floats: what a controller sample reads (a
        third of the cost of :meth:`mover_state`)."""
        q = self.mbs.systemData.GetODE2Coordinates()
        i1, i2 = self.mover_indices
        return -float(q[i1]), float(q[i2])

    def mover_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Current (s, v) of both movers [m, m/s]."""
        sd = self.mbs.systemData
        q = sd.GetODE2Coordinates()
        qt = sd.GetODE2Coordinates_t()
        i1, i2 = self.mover_indices
        return (np.array([-q[i1], q[i2]]), np.array([-qt[i1], qt[i2]]))

    def end_effector_acceleration(self, local: bool = False) -> np.ndarray:
        """Acceleration of E in the current state [m/s^2], shape (2,).

        Exudyn's own output of the long link (``ObjectFFRFreducedOrder``: frame
        acceleration, Euler, centripetal and Coriolis terms and the modal acceleration
        of the mesh node; a rigid link: ``RigidBody2D`` at E), from the ODE2
        coordinates and their first and second time derivatives; the mean over the
        nodes of the ``"E"`` marker, so it is the second time derivative of what the
        ``"E"`` sensor records. Costs about 3 us (one mesh node; the 15 nodes of
        ``joint_markers="section"`` about 40 us).

        Inside a pre-step user function (the ``controller`` of :func:`build_model`)
        the current state is the start of the step: this is then the acceleration at
        the end of the previous step, under the mover forces held over that step.

        In a fast motion (16 m/s^2) it agrees with the second difference of the E
        sensor's positions to 4e-4 m/s^2 (0.25 ms steps, ``tests/test_accelerometer.py``);
        with ``node_type="3d"`` the solver's accelerations of the Euler-parameter frame
        are off by up to 1e-2 m/s^2.

        Parameters
        ----------
        local : bool
            False: inertial axes. True: axes of the E section, x along the link axis
            and y perpendicular to it (rotated by :meth:`end_effector_angle`), the axes
            of an accelerometer fixed to the link at E.
        """
        get = self.mbs.GetObjectOutputSuperElement
        if self.end_effector_nodes is None:
            a = np.asarray(self.mbs.GetObjectOutputBody(
                self.long_link, _ACCELERATION,
                localPosition=[self.params.long_link.length, 0.0, 0.0]))[:2]
        elif self.end_effector_nodes.size == 1:
            a = np.asarray(get(self.long_link, _ACCELERATION,
                               int(self.end_effector_nodes[0])))[:2]
        else:
            a = np.mean([get(self.long_link, _ACCELERATION, int(k))
                         for k in self.end_effector_nodes], axis=0)[:2]
        if not local:
            return a
        phi = self.end_effector_angle()
        c, s = math.cos(phi), math.sin(phi)
        return np.array([c * a[0] + s * a[1], -s * a[0] + c * a[1]])

    def end_effector_angle(self) -> float:
        """Angle of the E section's link axis against the inertial x axis in the
        current state [rad].

        The frame's angle alpha1 (P1 -> E of the undeformed link) plus the elastic
        rotation of the section, ``atan(q @ end_effector_rotation_row)`` (tens of mrad
        in fast motions; zero for a rigid link): the angle by which the linear modal
        displacement field turns the section's material lines (the arctangent, not
        the linearised rotation itself, keeps the angle consistent with the mesh
        nodes' positions beyond first order).
        """
        angle = float(self.mbs.GetNodeOutput(self.frame_node, _ROTATION)[2])
        if self.end_effector_rotation_row is not None:
            q = self.mbs.GetNodeOutput(self.modal_node, _COORDINATES)
            angle += math.atan(float(np.dot(q, self.end_effector_rotation_row)))
        return angle

    def current_curvature(self) -> float:
        """Gauge curvature of the current state [1/m] (0 for a rigid link)."""
        if self.reduced is None:
            return 0.0
        q = np.asarray(self.mbs.systemData.GetODE2Coordinates())[self.modal_selection]
        return float(q.dot(self.reduced.gauge_row))

    def mover_positions_and_curvature(self) -> tuple[float, float, float]:
        """:meth:`mover_positions` and :meth:`current_curvature` from one read of the
        state, the same numbers (a sample of curvature control or of the end-effector
        loop reads both; each read costs 10-15 us in a run, caches cold)."""
        q = self.mbs.systemData.GetODE2Coordinates()
        i1, i2 = self.mover_indices
        kappa = 0.0 if self.reduced is None else \
            float(np.asarray(q)[self.modal_selection].dot(self.reduced.gauge_row))
        return -float(q[i1]), float(q[i2]), kappa

    def curvature(self, q_modal: np.ndarray) -> np.ndarray:
        """Gauge curvature [1/m] from modal coordinates.

        Parameters
        ----------
        q_modal : ndarray, shape (..., n_modes)
            Elastic coordinates.
        """
        if self.reduced is None:
            return np.zeros(np.shape(q_modal)[:-1])
        return np.asarray(q_modal) @ self.reduced.gauge_row


#: ObjectFFRFreducedOrderInterface per reduced link (by id, with a weak reference that
#: drops the entry with the link), load and frame node type: its reduced mass
#: invariants over 4545 dofs are most of a model build (about 25 ms), and
#: AddObjectFFRFreducedOrder only reads them
_FFRF_INTERFACES: dict[int, tuple[weakref.ref, dict]] = {}


def _ffrf_interface(red: ReducedLink, load_mass: float, load_position: float,
                    node_kind: str) -> ObjectFFRFreducedOrderInterface:
    entry = _FFRF_INTERFACES.get(id(red))
    if entry is None or entry[0]() is not red:
        key = id(red)
        entry = (weakref.ref(red, lambda _, key=key: _FFRF_INTERFACES.pop(key, None)), {})
        _FFRF_INTERFACES[key] = entry
    cache = entry[1]
    k = (load_mass, load_position, node_kind)
    if k not in cache:
        M_fe = red.mass_matrix
        if load_mass > 0:
            M_fe = red.mesh.with_point_masses([(load_position, load_mass)], base=M_fe)
        cache[k] = ObjectFFRFreducedOrderInterface(red.fem_interface(M_fe),
                                                   rigidBodyNodeType=node_kind)
    return cache[k]


def symbolic_value(mbs: exu.MainSystem, load) -> tuple:
    """A ``LoadCoordinate`` user function that returns a value Python sets.

    Returns
    -------
    value : exudyn.symbolic.Real
        ``value.SetValue(x)`` sets the load [N].
    user_function : exudyn.symbolic.UserFunction
        For the load's ``loadUserFunction``; keep it alive as long as the model.
    """
    from exudyn.advancedUtilities import CreateSymbolicUserFunction

    value = exu.symbolic.Real("load", 0.0)

    def held(mbs, t, load):
        return value
    return value, CreateSymbolicUserFunction(mbs, held, "loadUserFunction", load)


def section_centre(reduced: ReducedLink, name: str) -> int:
    """Mesh node at the centroid of interface section ``name`` ("P1", "J", "E").

    Raises
    ------
    ValueError
        If no node of the section lies at its centroid (an even number of nodes across
        the section).
    """
    nodes = reduced.interfaces[name]
    X = reduced.mesh.nodes[nodes]
    d = np.linalg.norm(X - X.mean(axis=0), axis=1)
    k = int(np.argmin(d))
    if d[k] > 1e-9:  # [m]; a node at the centroid differs from the mean by round-off only
        raise ParameterError(f"interface section {name!r} has no node at its centroid "
                             f"(nearest {d[k]:.3g} m away): use joint_markers='section'")
    return int(nodes[k])


def section_rotation_row(reduced: ReducedLink, name: str) -> np.ndarray:
    """Linearised in-plane rotation of interface section ``name`` against the link's
    frame per elastic coordinate [rad per coordinate], shape (n_modes,).

    The least-squares rotation of the section's nodes, theta = sum_i (d_i x u_i)_z /
    sum_i |d_i|^2 with d_i the in-plane position of node i from the section's centroid
    and u_i its modal displacement: exact for a section that the modes keep rigid (the
    interface sections, module docstring), whose displacements are
    u_i = u_0 + theta z x d_i. Such a field turns the section's material lines by
    atan(theta).
    """
    nodes = reduced.interfaces[name]
    d = reduced.mesh.nodes[nodes, :2]
    d = d - d.mean(axis=0)
    ux, uy = reduced.basis[3 * nodes], reduced.basis[3 * nodes + 1]
    return (d[:, 0] @ uy - d[:, 1] @ ux) / np.sum(d**2)


def _ground_coordinate_marker(mbs: exu.MainSystem) -> int:
    n = mbs.AddNode(eii.NodePointGround())
    return mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=n, coordinate=0))


def _fix_coordinate(mbs, m_ground, node, coordinate, offset=0.0, **kw):
    m = mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=node, coordinate=coordinate))
    return mbs.AddObject(eii.CoordinateConstraint(markerNumbers=[m_ground, m], offset=offset,
                                                  **kw))


def _rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@lru_cache(maxsize=8)
def stiffness_damping(params: ManipulatorParameters, method: str = "gramian") -> float:
    """Stiffness-proportional damping beta [s] giving ``params.long_link.damping_ratio``
    on the first mode with movers locked at ``params.long_link.damping_pose``.

    For D = beta K the modal damping ratio is zeta_k = beta omega_k / 2.
    """
    from .linear import locked_frequencies  # linear analysis builds models itself

    pose = kinematics.inverse(params, params.long_link.damping_pose)
    # on the reference markers: the centre-node ones move f1 by round-off (1e-16
    # relative), and a calibrated parameter should not depend on a speed option
    f1 = locked_frequencies(params, float(pose.s1), float(pose.s2), damping=0.0,
                            method=method, n=1, joint_markers="section")[0]
    return 2.0 * params.long_link.damping_ratio / (2.0 * np.pi * f1)


@threadpool_limits.wrap(limits=1)
def build_model(params: ManipulatorParameters | None = None, *,
                s0: tuple[float, float] | None = None,
                actuation: str = "position",
                motion: MoverMotionFn | None = None,
                controller: ForceCallback | None = None,
                forces: MoverMotionFn | None = None,
                friction: Friction | None = None,
                lock: tuple[int, ...] = (),
                flexible: bool = True,
                load: float | bool = 0.0,
                method: str = "gramian",
                reduced: ReducedLink | None = None,
                node_type: str = "planar",
                damping: float | None = None,
                sensors: bool = True,
                joint_markers: str = "centre",
                friction_function: str = "symbolic",
                sample_grid: tuple[float, float] | None = None) -> Model:
    """Build the Exudyn model of the manipulator.

    Parameters
    ----------
    params : ManipulatorParameters, optional
        Defaults to the reference rig.
    s0 : (float, float), optional
        Initial mover positions [m]; default: the pose with E at the damping pose
        (-0.6, -0.5). The initial state is the undeformed rest pose, which is static
        equilibrium (gravity acts out of plane).
    actuation : {"position", "force"}
    motion : callable, optional
        ``motion(t) -> (s1, s2)`` [m] for position actuation; None locks the movers at s0.
    controller : callable, optional
        ``controller(model, t) -> (F1, F2)`` [N] along s1, s2, called once per step
        with the state and time at the start of the step; the forces are held over the
        step (force actuation, zero-order hold). Returning None stops the simulation.
        None (no controller) applies zero force.
    forces : callable, optional
        ``forces(t) -> (F1, F2)`` [N], a continuous-time force signal evaluated inside
        the integrator (force actuation, e.g. open-loop feedforward replay); added to
        the controller's forces.
    friction : Friction, optional
        Stribeck friction on both rails, a connector inside the integrator (so the
        implicit solver sees its steep regularised sign); None: frictionless rails.
    lock : tuple of int
        Movers (1, 2) held at s0 in force actuation, e.g. ``(2,)`` for single-drive
        tests.
    flexible : bool
        False replaces the long link by a rigid body with the FE mass properties.
    load : float or bool
        Extra load mass at ``params.extra_load.position`` [kg], 0 to 10; True means
        ``params.extra_load.mass``, False none.
    method : str
        Reduction method passed to :func:`reduce_link` (ignored with ``reduced``).
    reduced : ReducedLink, optional
        Use this reduced body instead of :func:`reduce_link` ``(params, method)``;
        needs ``damping``.
    node_type : {"planar", "3d"}
        Frame node of the flexible link (see module docstring).
    damping : float, optional
        Stiffness-proportional damping beta [s]; default from :func:`stiffness_damping`.
    sensors : bool
        Add the standard sensors.
    joint_markers : {"centre", "section"}
        Markers of the flexible link's joints and of E: the centre node of each
        interface section (default) or the rigid 15-node section (the reference
        formulation; same constraint, about 1.8x slower; module docstring).
    friction_function : {"symbolic", "python"}
        Rail friction as an ``exudyn.symbolic`` user function evaluated in C++ (default)
        or as a Python callback (the reference; same function, a Python call per
        evaluation).
    sample_grid : (float, float), optional
        Origin and period [s] of the controller's samples: no integration step
        crosses a sample time, so that the controller samples on its grid also after
        Exudyn has shortened a step (a Newton failure on the steep rail friction
        otherwise left the following steps, and samples, up to half a step late).

    Notes
    -----
    Model construction runs BLAS single-threaded: the thread count changes the
    round-off of the FFRF invariants (dense products over 4545 dofs), and stick-slip
    friction amplifies such 1e-16 differences to 1e-8 in closed-loop results, so
    results would otherwise depend on the machine's core count and on what ran
    before in the process.
    """
    params = ManipulatorParameters() if params is None else params
    if actuation not in ("position", "force"):
        raise ParameterError(f"actuation = {actuation!r}; allowed: 'position', 'force'")
    # arguments that do not apply are refused rather than ignored
    for name, value, applies in (("motion", motion, "position"),
                                 ("controller", controller, "force"),
                                 ("forces", forces, "force"), ("lock", lock, "force")):
        if value and actuation != applies:
            raise ParameterError(f"{name}= applies to actuation = {applies!r} only, not "
                                 f"{actuation!r}")
    if not flexible and (reduced is not None or damping is not None
                         or method != "gramian" or node_type != "planar"):
        raise ParameterError("reduced=, damping=, method= and node_type= apply to the "
                             "flexible link only: flexible = False")
    if reduced is not None and damping is None:
        raise ParameterError("reduced= needs damping= (the stiffness-proportional damping "
                             "beta [s] of a reduced body that is not made from params)")
    if reduced is not None and method != "gramian":
        raise ParameterError("method= applies to the reduction build_model makes, not to a "
                             "given reduced= body")
    if node_type not in ("planar", "3d"):
        raise ParameterError(f"node_type = {node_type!r}; allowed: 'planar', '3d'")
    if joint_markers not in ("centre", "section"):
        raise ParameterError(f"joint_markers = {joint_markers!r}; allowed: 'centre', "
                             "'section'")
    if sample_grid is not None:
        if controller is None:
            raise ParameterError("sample_grid= applies to a controller= only")
        if not (len(sample_grid) == 2 and all(math.isfinite(v) for v in sample_grid)
                and sample_grid[1] > 0):
            raise ParameterError(f"sample_grid = {sample_grid!r}; allowed: (origin [s], "
                                 "period [s] > 0), both finite")
    if friction_function not in ("symbolic", "python"):
        raise ParameterError(f"friction_function = {friction_function!r}; allowed: "
                             "'symbolic', 'python'")
    load_mass = params.extra_load.mass if load is True else 0.0 if load is False else load
    if isinstance(load_mass, numbers.Real):  # numpy numbers too
        load_mass = float(load_mass)
    # RunSettings.load's range
    check_range("build_model", "load", load_mass, 0.0, 10.0, low_open=False,
                high_open=False)
    if s0 is None:
        pose = kinematics.inverse(params, params.long_link.damping_pose)
        s0 = (float(pose.s1), float(pose.s2))
    pose = kinematics.forward(params, s0[0], s0[1])
    ll, sl, rails = params.long_link, params.short_link, params.rails

    SC = exu.SystemContainer()
    mbs = SC.AddSystem()
    m_ground = _ground_coordinate_marker(mbs)
    o_ground = mbs.AddObject(eii.ObjectGround())

    # movers: drive coordinate is x relative to the rail centre
    mover_nodes, mover_markers = [], []
    for centre, x0 in ((rails.center1, -s0[0]), (rails.center2, s0[1])):
        n = mbs.AddNode(eii.NodePoint2D(referenceCoordinates=[centre, 0.0],
                                        initialCoordinates=[x0, 0.0]))
        mbs.AddObject(eii.MassPoint2D(mass=rails.mover_mass, nodeNumber=n))
        _fix_coordinate(mbs, m_ground, n, 1)
        mover_nodes.append(n)
        mover_markers.append(mbs.AddMarker(eii.MarkerNodePosition(nodeNumber=n)))

    # long link
    P1 = np.array([*pose.P1, 0.0])
    rot = _rotation_z(float(pose.alpha1))
    red = None
    modal_node = None
    markers = {}
    e_nodes = e_row = None
    beta = 0.0
    if flexible:
        red = reduced if reduced is not None else reduce_link(params, method)
        if damping is None:
            beta = stiffness_damping(params, method)
        else:
            beta = float(damping)
        if not beta >= 0.0:
            raise ParameterError(f"damping = {damping!r} s must be >= 0")
        node_kind = "NodeType.RotationRxyz" if node_type == "planar" \
            else "NodeType.RotationEulerParameters"
        cms = _ffrf_interface(red, load_mass, float(params.extra_load.position), node_kind)
        ffrf = cms.AddObjectFFRFreducedOrder(mbs, positionRef=P1, rotationMatrixRef=rot,
                                             stiffnessProportionalDamping=beta,
                                             name="longLink")
        o_long, n_frame = ffrf["oFFRFreducedOrder"], ffrf["nRigidBody"]
        modal_node = ffrf["nGenericODE2"]
        for name in INTERFACES:
            nodes = red.interfaces[name]
            if joint_markers == "centre":
                nodes = np.array([section_centre(red, name)])
                markers[name] = mbs.AddMarker(eii.MarkerSuperElementPosition(
                    bodyNumber=o_long, meshNodeNumbers=[int(nodes[0])],
                    weightingFactors=[1.0]))
            else:
                markers[name] = mbs.AddMarker(eii.MarkerSuperElementRigid(
                    bodyNumber=o_long, meshNodeNumbers=nodes,
                    weightingFactors=np.full(nodes.size, 1.0 / nodes.size)))
            if name == "E":
                e_nodes = nodes
        e_row = section_rotation_row(red, "E")
        half = params.end_effector.marker_spacing / 2
        for k, off in (("marker1", -half), ("marker2", half)):
            nodes = red.interfaces["E"]
            markers[k] = mbs.AddMarker(eii.MarkerSuperElementRigid(
                bodyNumber=o_long, meshNodeNumbers=nodes, offset=[off, 0.0, 0.0],
                weightingFactors=np.full(nodes.size, 1.0 / nodes.size)))
        if node_type == "planar":
            for c in (2, 3, 4):  # z, phi_x, phi_y of the Rxyz frame node
                _fix_coordinate(mbs, m_ground, n_frame, c)
        else:
            nodes = red.interfaces["P1"]
            m_P1 = mbs.AddMarker(eii.MarkerSuperElementRigid(  # the joint needs rotations
                bodyNumber=o_long, meshNodeNumbers=nodes,
                weightingFactors=np.full(nodes.size, 1.0 / nodes.size)))
            m_g = mbs.AddMarker(eii.MarkerBodyRigid(bodyNumber=o_ground, localPosition=P1))
            mbs.AddObject(eii.GenericJoint(markerNumbers=[m_g, m_P1],
                                           constrainedAxes=[0, 0, 1, 1, 1, 0],
                                           rotationMarker0=rot))
    else:
        m, xc, I_P1 = rigid_link_inertia(params, load_mass)
        n_frame = mbs.AddNode(eii.NodeRigidBody2D(
            referenceCoordinates=[P1[0], P1[1], float(pose.alpha1)]))
        o_long = mbs.AddObject(eii.RigidBody2D(mass=m,
                                               inertia=I_P1,  # about the node (P1)
                                               centerOfMass=[xc, 0.0],
                                               nodeNumber=n_frame))
        half = params.end_effector.marker_spacing / 2
        for name, x in (("P1", 0.0), ("J", ll.joint_position), ("E", ll.length),
                        ("marker1", ll.length - half), ("marker2", ll.length + half)):
            markers[name] = mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=o_long,
                                                                 localPosition=[x, 0, 0]))

    # short link, frame at its centre
    centre = 0.5 * (pose.P2 + pose.J)
    n_short = mbs.AddNode(eii.NodeRigidBody2D(
        referenceCoordinates=[centre[0], centre[1], float(pose.alpha2)]))
    o_short = mbs.AddObject(eii.RigidBody2D(mass=sl.mass, inertia=sl.inertia,
                                            nodeNumber=n_short))
    m_s2 = mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=o_short,
                                                localPosition=[-sl.length / 2, 0, 0]))
    m_sJ = mbs.AddMarker(eii.MarkerBodyPosition(bodyNumber=o_short,
                                                localPosition=[sl.length / 2, 0, 0]))
    markers["J_short"] = m_sJ
    for pair in ((mover_markers[0], markers["P1"]), (mover_markers[1], m_s2),
                 (m_sJ, markers["J"])):
        mbs.AddObject(eii.RevoluteJoint2D(markerNumbers=list(pair)))

    model = Model(SC, mbs, params, red, actuation, tuple(mover_nodes), n_frame, o_long,
                  n_short, o_short, modal_node=modal_node, markers=markers,
                  stiffness_damping=beta, load_mass=load_mass, initial_s=tuple(s0),
                  end_effector_nodes=e_nodes, end_effector_rotation_row=e_row)

    # actuation
    if actuation == "position":
        model.mover_constraints = tuple(
            _fix_coordinate(mbs, m_ground, mover_nodes[k], 0, offset=sign * s0[k])
            for k, sign in ((0, -1.0), (1, 1.0)))
        if motion is not None:
            c1, c2 = model.mover_constraints

            def pre_step(mbs_, t):
                # t is the time the step solves for; an index-3 position constraint
                # only needs s(t) there: one Python call per step instead of one per
                # Newton iteration and mover (offsetUserFunction: ~14 calls per step)
                s1, s2 = motion(t)
                mbs_.SetObjectParameter(c1, "offset", -s1)
                mbs_.SetObjectParameter(c2, "offset", s2)
                return True
            mbs.SetPreStepUserFunction(pre_step)
    else:
        loads, values = [], []
        for k, (n, sign) in enumerate(zip(mover_nodes, (-1.0, 1.0))):
            m = mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=n, coordinate=0))
            loads.append(mbs.AddLoad(eii.LoadCoordinate(markerNumber=m, load=0.0)))
            value, uf = symbolic_value(mbs, loads[-1])
            mbs.SetLoadParameter(loads[-1], "loadUserFunction", uf)
            values.append(value)
            model.user_functions.append(uf)
            if forces is not None:
                mbs.AddLoad(eii.LoadCoordinate(
                    markerNumber=m, loadUserFunction=lambda mbs_, t, load, k=k, sign=sign:
                    sign * forces(t)[k]))
        model.mover_loads = tuple(loads)
        model.mover_force_values = tuple(values)
        for k in lock:
            if k not in (1, 2):
                raise ParameterError(f"lock = {lock!r}: movers are numbered 1 and 2")
            _fix_coordinate(mbs, m_ground, mover_nodes[k - 1], 0,
                            offset=(-s0[0], s0[1])[k - 1])
        if controller is not None:
            start = exu.ConfigurationType.StartOfStep
            get_time = mbs.systemData.GetTime
            set_time = mbs.systemData.SetTime
            set1, set2 = (v.SetValue for v in values)
            g0, gh = (0.0, 0.0) if sample_grid is None else sample_grid
            # [running solver, its step data, size before the last clip, clipped size]
            clip = [None, None, 0.0, -1.0]

            def pre_step(mbs_, t):
                if gh:
                    # after Exudyn has shortened a step (a Newton failure on the rail
                    # friction) its steps need not end on the sample grid any more; a
                    # step that would cross a sample time ends there instead, and the
                    # step after it has the size from before the clip again
                    solver = mbs_.sys["dynamicSolver"]
                    if solver is not clip[0]:  # a new integration of this model
                        clip[:] = [solver, solver.it, 0.0, -1.0]
                    it = clip[1]
                    dt = it.currentStepSize
                    t0 = t - dt
                    if dt == clip[3]:  # not reduced since the clip: undo it
                        dt = clip[2]
                        t = min(t0 + dt, it.endTime)
                    g = g0 + (math.floor((t0 - g0) / gh + 1e-6) + 1) * gh
                    if t > g + 1e-9 * gh:
                        clip[2], clip[3] = dt, g - t0
                        t = g
                    else:
                        clip[3] = -1.0
                        if 0.0 < g - t < 1e-3 * gh and g <= it.endTime:
                            t = g  # no sliver of a step left before the sample
                    if t != it.currentTime:
                        it.currentTime = t
                        it.currentStepSize = t - t0
                        set_time(t)
                # t is the end of the step; the state the controller samples (and its
                # clock) is the one at the start: a zero-order hold over the step
                F = controller(model, get_time(start))
                if F is None:  # the controller asks to stop the simulation
                    return False
                set1(-F[0])  # as set_mover_forces, without its lookups per sample
                set2(F[1])
                return True
            mbs.SetPreStepUserFunction(pre_step)

    if friction is not None:
        connectors = []
        for n in mover_nodes:
            m = mbs.AddMarker(eii.MarkerNodeCoordinate(nodeNumber=n, coordinate=0))
            # the connector's force acts against its "spring force": return +F(v)
            connectors.append(mbs.AddObject(eii.CoordinateSpringDamper(
                markerNumbers=[m_ground, m],
                springForceUserFunction=lambda mbs_, t, i, d, v, k, c, o, f=friction:
                stribeck_scalar(f, v))))
        if friction_function == "symbolic":
            # the same function recorded as an expression tree: evaluated in C++,
            # without a Python call per residual and Jacobian column
            uf = symbolic_stribeck(mbs, friction, connectors[0])
            model.user_functions.append(uf)
            for c in connectors:
                mbs.SetObjectParameter(c, "springForceUserFunction", uf)

    if sensors:
        _add_sensors(model)
    mbs.Assemble()
    sd = mbs.systemData
    model.mover_indices = tuple(int(sd.GetNodeLTGODE2(n)[0]) for n in mover_nodes)
    if modal_node is not None:
        idx = model.modal_indices = np.asarray(sd.GetNodeLTGODE2(modal_node))
        first = int(idx[0])
        model.modal_selection = (slice(first, first + idx.size) if np.array_equal(
            idx, np.arange(first, first + idx.size)) else idx)
    return model


def _add_sensors(model: Model) -> None:
    mbs = model.mbs
    ovt = exu.OutputVariableType
    s = model.sensors
    for name in ("E", "J", "J_short", "marker1", "marker2"):
        s[name] = mbs.AddSensor(eii.SensorMarker(markerNumber=model.markers[name],
                                                 outputVariableType=ovt.Position,
                                                 storeInternal=True, writeToFile=False))
    for k, n in enumerate(model.mover_nodes):
        s[f"mover{k + 1}"] = mbs.AddSensor(eii.SensorNode(
            nodeNumber=n, outputVariableType=ovt.Coordinates, storeInternal=True,
            writeToFile=False))
        s[f"mover{k + 1}_t"] = mbs.AddSensor(eii.SensorNode(
            nodeNumber=n, outputVariableType=ovt.Coordinates_t, storeInternal=True,
            writeToFile=False))
    for k, c in enumerate(model.mover_constraints):
        s[f"force{k + 1}"] = mbs.AddSensor(eii.SensorObject(
            objectNumber=c, outputVariableType=ovt.Force, storeInternal=True,
            writeToFile=False))
    for k, ld in enumerate(model.mover_loads):
        s[f"force{k + 1}"] = mbs.AddSensor(eii.SensorLoad(loadNumber=ld, storeInternal=True,
                                                          writeToFile=False))
    if model.modal_node is not None:
        s["modal"] = mbs.AddSensor(eii.SensorNode(
            nodeNumber=model.modal_node, outputVariableType=ovt.Coordinates,
            storeInternal=True, writeToFile=False))
