"""Lab configuration: validation at the edge, with the field named."""

import pytest

from control.config import BoardConfig, LabConfig
from control.errors import ConfigError
from control.labconfig_io import load_lab_config


@pytest.mark.parametrize(
    ("field", "value"),
    [("mass_kg", -1.0), ("mass_kg", 0.0), ("length_m", 0.0), ("width_m", -0.5), ("thickness_m", float("nan"))],
)
def test_non_positive_or_non_finite_board_values_are_rejected_by_name(field, value):
    with pytest.raises(ConfigError, match=rf"board\.{field}"):
        BoardConfig(**{field: value})


def test_overrides_are_validated_and_unknown_fields_named():
    assert load_lab_config(overrides=["board.mass_kg=12.5"]).board.mass_kg == 12.5
    with pytest.raises(ConfigError, match=r"board\.mass_kg"):
        load_lab_config(overrides=["board.mass_kg=-3"])
    with pytest.raises(ConfigError, match="'weight'"):
        load_lab_config(overrides=["board.weight=3"])
    with pytest.raises(ConfigError, match="must be a number"):
        load_lab_config(overrides=["board.mass_kg=heavy"])


def test_config_file_is_read_and_checked(tmp_path):
    path = tmp_path / "lab.toml"
    path.write_text("[lab.board]\nmass_kg = 9.0\n[lab.physics]\nsolver_iterations = 20\n")
    cfg = load_lab_config(path)
    assert cfg.board.mass_kg == 9.0
    assert cfg.physics.solver_iterations == 20
    with pytest.raises(ConfigError, match="not found"):
        load_lab_config(tmp_path / "missing.toml")


def test_defaults_validate():
    LabConfig()


def test_the_shipped_example_hardware_description_validates() -> None:
    from control.backends.hardware.backend import load_hardware_config
    from experiments.localserver import ROOT

    cfg = load_hardware_config(ROOT / "experiments" / "hardware" / "example-lab.toml")
    assert set(cfg.netft) == {"left", "right"}
    assert cfg.mocap["natnet_version"] == "auto"
    assert cfg.ros["url"].startswith("ws://")
    assert cfg.dry_run is False
