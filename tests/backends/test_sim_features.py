"""The sim backend's named features (tamp.backends.base): what it is asked for, it does."""

from __future__ import annotations

import numpy as np
import pytest

from robots.models import RH_P12_RN
from tamp.backends.base import (
    GuardedMotion,
    ObservesBlocks,
    Renders,
    SensesWrench,
    SteppedPhysics,
    ValidatesTrajectories,
    features_of,
    require,
)
from tamp.backends.sim import SimBackend
from tamp.errors import NotSupported


@pytest.fixture(scope="module")
def backend():
    with SimBackend() as b:
        yield b


def test_the_sim_backend_has_the_features_it_claims(backend) -> None:
    assert isinstance(backend, ObservesBlocks) and isinstance(backend, SensesWrench)
    assert isinstance(backend, SteppedPhysics) and isinstance(backend, Renders)
    assert not isinstance(backend, ValidatesTrajectories) and not isinstance(backend, GuardedMotion)
    assert set(features_of(backend)) == {"ObservesBlocks", "SensesWrench", "SteppedPhysics", "Renders"}
    with pytest.raises(NotSupported, match="sim backend has no GuardedMotion feature, which a test needs"):
        require(backend, GuardedMotion, "a test")


def test_the_wrist_reads_the_gripper_weight_at_rest_and_zeroes(backend) -> None:
    backend.settle(0.5)
    w = backend.wrist_wrench()
    m = 0.5  # rh_p12_rn: housing 0.4 kg + two 0.05 kg fingers (robots/grippers/rh_p12_rn.urdf)
    assert RH_P12_RN.name == "rh_p12_rn"
    assert w[2] == pytest.approx(-m * 9.81, rel=0.02)  # the load pulls the flange down
    assert np.linalg.norm(w[:2]) < 0.05 * m * 9.81
    backend.zero_wrench()
    backend.settle(0.1)
    assert np.linalg.norm(backend.wrist_wrench()[:3]) < 0.05


def test_recording_keeps_frames_and_stops(backend) -> None:
    backend.start_recording(0.05)
    backend.settle(0.2)
    frames = backend.stop_recording()
    assert len(frames) == 4 and frames[0].shape == (360, 480, 3) and frames[0].dtype == np.uint8
    backend.settle(0.1)
    assert backend.stop_recording() == []
