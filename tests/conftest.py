import atexit
import os
import shutil
import tempfile

import pytest

from lambda_exu.models import kinematics
from lambda_exu.models.parameters import ManipulatorParameters

# feedforward disk cache of the test session, not ~/.cache: made by the first process
# (pytest's, or xdist's controller), inherited by its test processes and subprocesses
if "LAMBDA_EXU_CACHE" not in os.environ:
    os.environ["LAMBDA_EXU_CACHE"] = tempfile.mkdtemp(prefix="lambda-exu-test-")
    atexit.register(shutil.rmtree, os.environ["LAMBDA_EXU_CACHE"], True)

# the three reference poses of docs/parameters.md
POSES = [(-0.6, -0.5), (-0.8, -0.3), (-0.75, -0.25)]


@pytest.fixture(scope="session")
def params():
    return ManipulatorParameters()


@pytest.fixture(scope="session")
def pose_s(params):
    """Mover positions (s1, s2) of the three reference poses."""
    out = []
    for E in POSES:
        p = kinematics.inverse(params, E)
        out.append((float(p.s1), float(p.s2)))
    return out


@pytest.hookimpl(optionalhook=True)  # pytest-xdist's hook: none without it
def pytest_xdist_auto_num_workers(config):
    """Test processes of ``-n auto``: the usable cores, at most 4 (the heaviest tests
    run pools of their own; more processes than cores only contend). None leaves
    xdist's own choice, e.g. ``PYTEST_XDIST_AUTO_NUM_WORKERS``."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None
    cores = (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
             else os.cpu_count() or 1)
    return max(1, min(cores, 4))
