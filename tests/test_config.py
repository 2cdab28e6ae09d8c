"""The shipped YAML is the documented default, and bad files name file, field and value."""

from pathlib import Path

import pytest

from flyanchor.cli import main
from flyanchor.config import STACK_YAML_HEADER, StackConfig, default_stack_config_path, dump_documented_yaml, load_stack_config
from flyanchor.config_loader import ConfigError


def test_shipped_yaml_is_generated_from_the_models() -> None:
    text = default_stack_config_path().read_text(encoding="utf-8")
    assert text == dump_documented_yaml(StackConfig(), STACK_YAML_HEADER), "run `flyanchor config-dump --out flyanchor/data/stack.yaml`"
    assert load_stack_config() == StackConfig()


def test_every_field_documented() -> None:
    def walk(model_cls, prefix=""):
        for name, field in model_cls.model_fields.items():
            assert field.description, f"{prefix}{name} has no description"
            ann = field.annotation
            if isinstance(ann, type) and hasattr(ann, "model_fields"):
                walk(ann, f"{prefix}{name}.")

    walk(StackConfig)


def test_invalid_value_names_file_field_value(tmp_path: Path) -> None:
    bad = tmp_path / "stack.yaml"
    bad.write_text("recognition:\n  voxel_size_m: -0.01\n", encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        load_stack_config(bad)
    msg = str(exc.value)
    assert str(bad) in msg and "recognition.voxel_size_m" in msg and "-0.01" in msg


def test_unknown_field_and_bad_yaml_rejected(tmp_path: Path) -> None:
    typo = tmp_path / "typo.yaml"
    typo.write_text("pid:\n  kp_xyzz: [1, 1, 1]\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="pid.kp_xyzz"):
        load_stack_config(typo)
    broken = tmp_path / "broken.yaml"
    broken.write_text("camera: [unclosed\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="line"):
        load_stack_config(broken)
    with pytest.raises(ConfigError, match="cannot read"):
        load_stack_config(tmp_path / "missing.yaml")


def test_config_check_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config-check", str(default_stack_config_path())]) == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("wire_drive:\n  t_max_n: 0\n", encoding="utf-8")
    assert main(["config-check", str(bad)]) == 2
    assert "wire_drive.t_max_n" in capsys.readouterr().out


def test_shipped_mission_example_is_the_documented_default_and_loads(tmp_path) -> None:
    from flyanchor.mission.runner import MISSION_YAML_HEADER, MissionConfig, default_scan_aims, load_mission_config

    path = Path(__file__).resolve().parents[1] / "config" / "mission.example.yaml"
    assert path.read_text(encoding="utf-8") == dump_documented_yaml(MissionConfig(), MISSION_YAML_HEADER), \
        "run `flyanchor config-dump --mission --out config/mission.example.yaml`"
    assert load_mission_config(path) == MissionConfig()
    assert default_scan_aims(1) == [(2.0, 0.0, 1.4)] and len(default_scan_aims(4)) == 2
    bad = tmp_path / "mission.yaml"
    bad.write_text("tension_timeout_s: -3\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"mission.yaml.*tension_timeout_s.*-3"):
        load_mission_config(bad)
    # the CLI refuses it before building a world (exit 2, the error names file and field)
    assert main(["run", "cliff", "--mission", str(bad), "--detector", "oracle", "--no-record", "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o" / "report.json").exists()


@pytest.mark.parametrize("field, value", [("t_max_n", 181.0), ("t_max_n", 5000.0), ("max_length_m", 5.4)])
def test_config_check_refuses_a_winch_beyond_cubix_limits(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                          field: str, value: float) -> None:
    """The wire drive's tension and wire length are bounded by CubiX's (flyanchor.limits)."""
    from flyanchor.limits import CUBIX_MAX_TENSION_N, CUBIX_MAX_WIRE_LENGTH_M

    bad = tmp_path / "winch.yaml"
    bad.write_text(f"wire_drive:\n  {field}: {value}\n", encoding="utf-8")
    assert main(["config-check", str(bad)]) == 2
    out = capsys.readouterr().out
    assert f"wire_drive.{field}" in out and str(value).rstrip("0").rstrip(".") in out
    limit = CUBIX_MAX_TENSION_N if field == "t_max_n" else CUBIX_MAX_WIRE_LENGTH_M
    ok = tmp_path / "ok.yaml"
    ok.write_text(f"wire_drive:\n  {field}: {limit}\n", encoding="utf-8")
    assert main(["config-check", str(ok)]) == 0
