import dataclasses
import json

import pytest

from lambda_exu.models.parameters import (Drive, EndEffector, Friction, LongLink,
                                          ManipulatorParameters, Rails, ShortLink)
from lambda_exu.exceptions import ParameterError


def test_reference_values_and_derived(params):
    ll = params.long_link
    assert ll.mass == pytest.approx(2700 * 1.0 * 0.004 * 0.04)
    assert ll.bending_stiffness == pytest.approx(70e9 * 0.04 * 0.004**3 / 12)
    assert params.short_link.inertia == pytest.approx(0.25 * 0.375**2 / 12)


def test_round_trip_dict_and_json(params):
    p2 = ManipulatorParameters.from_json(params.to_json())
    assert p2 == params
    d = params.to_dict()
    d["rails"]["mover_mass"] = 3.5
    assert ManipulatorParameters.from_dict(d).rails.mover_mass == 3.5
    # partial dicts keep the defaults
    assert ManipulatorParameters.from_dict({"drive": {"sample_time": 2e-3}}).drive == \
        Drive(sample_time=2e-3)
    json.dumps(d)


@pytest.mark.parametrize("factory, field, value", [
    (LongLink, "length", -1.0),
    (LongLink, "density", 0.0),
    (LongLink, "youngs_modulus", float("nan")),
    (LongLink, "joint_position", 1.2),
    (LongLink, "joint_position", 0.0),
    (LongLink, "damping_ratio", -0.01),
    (LongLink, "poissons_ratio", 0.5),
    (ShortLink, "mass", -0.25),
    (Rails, "mover_mass", 0.0),
    (EndEffector, "mass", -1.0),
    (Friction, "viscous", -1.0),
    (Friction, "static", 5.0),  # below the Coulomb level
    (Drive, "sample_time", 0.0),
])
def test_bad_values_name_field_and_range(factory, field, value):
    with pytest.raises(ValueError) as err:
        factory(**{field: value})
    msg = str(err.value)
    assert field in msg and "range" in msg


def test_a_bound_from_another_field_is_named():
    """'Friction.static = 15.0 is outside [500, inf)' after setting coulomb = 500 did not
    say where 500 came from."""
    from lambda_exu.models.parameters import Camera

    with pytest.raises(ParameterError, match=r"^Friction.static = 15.0 is outside the "
                                             r"allowed range \[500, inf\) \(static friction "
                                             r"is at least coulomb = 500 N\)$"):
        Friction(coulomb=500.0)
    with pytest.raises(ParameterError, match=r"Camera.exposure = 0.02 .* \(at most a frame "
                                             r"at the faster rate, 100 fps\)$"):
        Camera(exposure=0.02)


def test_short_link_that_cannot_close_the_loop():
    with pytest.raises(ValueError, match="cannot close the loop"):
        ManipulatorParameters(short_link=ShortLink(length=0.05),
                              rails=Rails(center1=1.5, center2=-0.5, stroke=0.1))
    with pytest.raises(ValueError, match="toggle"):
        ManipulatorParameters(short_link=ShortLink(length=0.7))


def test_unknown_names_rejected():
    with pytest.raises(ValueError, match="unknown parameter group"):
        ManipulatorParameters.from_dict({"motor": {}})
    with pytest.raises(ValueError, match="mover_mas"):
        ManipulatorParameters.from_dict({"rails": {"mover_mas": 3.0}})


def test_joint_must_lie_on_mesh_node():
    with pytest.raises(ValueError, match="mesh node"):
        LongLink(joint_position=0.605)


def test_frozen(params):
    with pytest.raises(dataclasses.FrozenInstanceError):
        params.rails.stroke = 0.5


@pytest.mark.parametrize("pose, why", [((5.0, 5.0), "below the rails"),
                                       ((-0.6, -0.95), "toggle limit")])
def test_an_unreachable_damping_pose_is_named(pose, why):
    """It was accepted and failed in build_model as 'E = (5, 5) m is unreachable',
    naming no field."""
    with pytest.raises(ParameterError, match=rf"^LongLink.damping_pose = .*: E = .* is "
                                             rf"unreachable: .*{why}"):
        ManipulatorParameters().updated({"long_link": {"damping_pose": pose}})


@pytest.mark.parametrize("pose", [(1.0,), (0.1, float("nan")), "ab", (0.1, True)])
def test_damping_pose_is_a_point(pose):
    with pytest.raises(ParameterError, match=r"LongLink.damping_pose = .* must be a point "
                                             r"\(x, y\): two finite numbers"):
        ManipulatorParameters().updated({"long_link": {"damping_pose": pose}})


def test_from_json_says_it_takes_text():
    with pytest.raises(ParameterError, match=r"not valid JSON: .*\(from_json takes JSON "
                                             r"text; for a file pass Path"):
        ManipulatorParameters.from_json("/nonexistent.json")
    with pytest.raises(ParameterError) as err:  # JSON text: no hint
        ManipulatorParameters.from_json("{nope")
    assert "from_json takes" not in str(err.value)


@pytest.mark.parametrize("group", ["rails", "drive", "long_link"])
def test_a_group_of_another_type_is_a_type_error(params, group):
    """replace() takes whole groups: a dict of fields there raised an AttributeError
    from the loop-closure check ('dict' object has no attribute 'center1'); now a
    TypeError naming the group's class and updated()."""
    with pytest.raises(TypeError, match=rf"^ManipulatorParameters\.{group} must be "
                       rf"{type(getattr(params, group)).__name__} .*not dict; .*updated"):
        params.replace(**{group: {"stroke": 0.2}})


def test_a_subclass_keeps_its_own_defaults_and_fields():
    """The group check reads the groups of ManipulatorParameters itself: a subclass
    with a lambda default or a field of its own is no group to check."""
    from dataclasses import dataclass, field

    from lambda_exu.models.parameters import ManipulatorParameters, Rails

    @dataclass(frozen=True)
    class MyRig(ManipulatorParameters):
        rails: Rails = field(default_factory=lambda: Rails(stroke=0.12))
        label: str = "rig B"

    rig = MyRig()
    assert rig.rails.stroke == 0.12 and rig.label == "rig B"
    with pytest.raises(TypeError, match=r"ManipulatorParameters\.rails must be Rails"):
        MyRig(rails={"stroke": 0.2})


def test_every_group_replaces_its_fields(params):
    """p.rails.replace(stroke=0.2) was an AttributeError (RunSettings and the whole set
    have replace); a group's copy is validated like its construction."""
    for f in dataclasses.fields(params):
        group = getattr(params, f.name)
        name = dataclasses.fields(group)[0].name
        assert group.replace() == group
        assert group.replace(**{name: getattr(group, name)}) == group
    q = params.replace(rails=params.rails.replace(stroke=0.2))
    assert q.difference(params) == {"rails.stroke": [0.2, 0.3]}
    with pytest.raises(TypeError, match=r"^Rails: unknown field\(s\) \['strok'\]; allowed"):
        params.rails.replace(strok=0.2)
    with pytest.raises(ParameterError, match="Rails.stroke = -0.1 is outside"):
        params.rails.replace(stroke=-0.1)
