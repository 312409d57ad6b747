"""The faster formulation of issue 15 against the one it replaced: centre-node joint
markers, the symbolic rail friction, the dense linear solver, the tabulated gains and
the choice of the compiled Exudyn module."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from lambda_exu.controllers.cases import get_case
from lambda_exu.controllers.closed_loop import CascadePair
from lambda_exu.controllers.scheduling import GainTable, gain_schedule
from lambda_exu.experiments.demo import example_mover_motion
from lambda_exu.inversion.cache import cached_feedforward
from lambda_exu.models.assembly import build_model, section_centre
from lambda_exu.models.friction import stribeck_scalar
from lambda_exu.models.reduction import INTERFACES, reduce_link
from lambda_exu.models.simulation import integrate

T_END = 2.5  # [s] of line-0.5: rest, the 0.5 s motion and the movers coming to rest


def test_interface_sections_move_rigidly(params):
    """The premise of the centre-node markers: every mode moves each interface section
    as a rigid body, so its centre node moves as the section mean, and P1 not at all."""
    red = reduce_link(params)
    X = red.mesh.nodes
    U = red.basis.reshape(-1, 3, red.n_modes)
    for name in INTERFACES:
        nodes = red.interfaces[name]
        c = section_centre(red, name)
        r = X[nodes] - X[c]
        assert np.abs(r.mean(axis=0)).max() < 1e-15  # the centre node is the centroid
        for k in range(red.n_modes):
            u = U[nodes, :, k]
            # least-squares rigid motion u_i = t + w x r_i of the section
            A = np.zeros((3 * nodes.size, 6))
            for i, (x, y, z) in enumerate(r):
                A[3 * i:3 * i + 3, :3] = np.eye(3)
                A[3 * i:3 * i + 3, 3:] = [[0, z, -y], [-z, 0, x], [y, -x, 0]]
            fit, *_ = np.linalg.lstsq(A, u.ravel(), rcond=None)
            scale = max(np.abs(U[:, :, k]).max(), 1.0)
            # measured 1.1e-15 relative: RBE2 sections are rigid to round-off
            assert np.abs(A @ fit - u.ravel()).max() < 1e-13 * scale
            assert np.abs(U[c, :, k] - u.mean(axis=0)).max() < 1e-13 * scale
        if name == "P1":
            assert not np.any(U[nodes])  # the body frame: no modal motion at all


def test_centre_markers_give_the_section_markers_motion(params):
    s0, motion = example_mover_motion(params)
    runs = [integrate(build_model(params, s0=s0, motion=motion, joint_markers=m), 2.0)
            for m in ("centre", "section")]
    # same constraint; the centre node differs from the 15-node mean by round-off
    # (1e-16 relative), measured 8e-16 m after 2000 steps
    np.testing.assert_allclose(runs[0].E, runs[1].E, rtol=0, atol=1e-12)
    np.testing.assert_allclose(runs[0].kappa, runs[1].kappa, rtol=0, atol=1e-10)


def test_symbolic_friction_is_the_python_function(params):
    model = build_model(params, actuation="force", friction=params.friction)
    uf = model.user_functions[-1]
    v = np.concatenate([np.linspace(-3e-3, 3e-3, 601), np.linspace(-1.0, 1.0, 201),
                        [0.0, -0.0, 1e-300, 5e-5, -5e-5]])
    symbolic = [uf.Evaluate(model.mbs, 0.0, 0, 0.0, x, 0.0, 0.0, 0.0) for x in v]
    python = [stribeck_scalar(params.friction, x) for x in v]
    assert symbolic == python  # same operations in the same order: to the last bit


@pytest.fixture(scope="module")
def line(params):
    return cached_feedforward(params, "line-0.5", "elastic", params.drive.sample_time)


def _closed_loop(params, ff, quantise=False, build_kw=None, solver_kw=None):
    h = params.drive.sample_time
    ctrl = CascadePair(params, get_case(1), ff, h, quantise)
    model = build_model(params, s0=(float(ff.s[0, 0]), float(ff.s[0, 1])),
                        actuation="force", controller=ctrl, friction=params.friction,
                        **(build_kw or {}))
    res = integrate(model, T_END, h, **(solver_kw or {}))
    return res, ctrl


@pytest.fixture(scope="module")
def default_run(params, line):
    return _closed_loop(params, line)


@pytest.mark.parametrize("change, build_kw, solver_kw, atol", [
    # the recorded expression is the Python function to the last bit (test above)
    ("python friction", {"friction_function": "python"}, {}, 0.0),
    # LU of the same ~30 x 30 system: round-off only, measured 1e-14 m
    ("sparse solver", {}, {"linear_solver": "sparse"}, 1e-12),
    # the markers' round-off, measured 1.5e-14 m on ellipse-2
    ("section markers", {"joint_markers": "section"}, {}, 1e-12),
])
def test_closed_loop_matches_the_previous_formulation(params, line, default_run, change,
                                                      build_kw, solver_kw, atol):
    """Encoder quantisation off: with it, round-off flips encoder counts and E moves by
    about a micron, which the reference tests' tolerances cover."""
    res, ctrl = default_run
    other, _ = _closed_loop(params, line, build_kw=build_kw, solver_kw=solver_kw)
    assert np.array_equal(res.t, other.t)
    np.testing.assert_allclose(res.E, other.E, rtol=0, atol=atol)


def test_solver_statistics(default_run):
    st = default_run[0].solver
    assert st.steps >= round(T_END / 1e-3)
    # Newton needs at least one iteration and one Jacobian per step (fresh per step)
    assert 1.0 <= st.iterations_per_step < 5.0
    assert 1.0 <= st.jacobians_per_step < 1.5
    assert st.total_time > 0.0


def test_gain_table_is_the_schedule(params):
    schedule = gain_schedule(params)
    nominal = get_case(1).gains
    table = GainTable(schedule, nominal)
    x = schedule.sums
    rng = np.random.default_rng(3)
    points = np.concatenate([x, 0.5 * (x[1:] + x[:-1]), np.nextafter(x, np.inf),
                             np.nextafter(x, -np.inf), [x[0] - 0.1, x[-1] + 0.1],
                             rng.uniform(x[0], x[-1], 2000)])
    for s in points.tolist():
        both = table.both(s)
        for k in (0, 1):
            g = schedule.gains(nominal, k, s)
            assert table(k, s) == (g.Pp, g.Pv, g.Iv)  # same arithmetic as np.interp
            assert both[2 * k:2 * k + 2] == (g.Pp, g.Iv)


def _module_in_subprocess(value: str | None, code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "LAMBDA_EXU_EXUDYN"}
    if value is not None:
        env["LAMBDA_EXU_EXUDYN"] = value
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=120)


def _has_avx2() -> bool:
    with open("/proc/cpuinfo") as f:
        return any("avx2" in line.split() for line in f if line.startswith("flags"))


@pytest.mark.skipif(not sys.platform.startswith("linux") or not _has_avx2(),
                    reason="Exudyn loads its fast module only on CPUs with AVX2")
def test_exudyn_module_setting():
    code = ("import json; from lambda_exu.exudyn_module import loaded_module; "
            "print(json.dumps(loaded_module()))")
    for value, expected in ((None, "fast"), ("fast", "fast"), ("normal", "normal"),
                            (" Normal ", "normal")):
        done = _module_in_subprocess(value, code)
        assert done.returncode == 0, done.stderr
        assert json.loads(done.stdout) == expected  # stdout is the JSON alone
    done = _module_in_subprocess("quick", code)
    assert done.returncode != 0
    assert "LAMBDA_EXU_EXUDYN = 'quick'; allowed: 'fast', 'normal'" in done.stderr
