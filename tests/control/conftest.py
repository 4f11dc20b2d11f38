import numpy as np
import pytest

from control.config import LabConfig, SensorConfig


@pytest.fixture
def exact_sensors() -> LabConfig:
    """The lab with bias- and noise-free sensors, for balance checks against physics."""
    return LabConfig(
        sensors=SensorConfig(
            ft_force_bias_n=0.0,
            ft_torque_bias_nm=0.0,
            ft_force_noise_n=0.0,
            ft_torque_noise_nm=0.0,
            mocap_position_noise_m=0.0,
            mocap_angle_noise_rad=0.0,
            joint_position_noise_rad=0.0,
        )
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)
