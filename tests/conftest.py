import os
import tempfile

import pytest

from lambda_exu.models import kinematics
from lambda_exu.models.parameters import ManipulatorParameters

# feedforward disk cache of the test session (subprocesses inherit it), not ~/.cache
os.environ.setdefault("LAMBDA_EXU_CACHE", tempfile.mkdtemp(prefix="lambda-exu-test-"))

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


def pytest_xdist_auto_num_workers(config):
    """Test processes of ``-n auto``: the cores, at most 4 (the heaviest tests run
    pools of their own; more processes than cores only contend)."""
    return max(1, min(os.cpu_count() or 1, 4))
