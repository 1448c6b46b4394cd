"""Config loading: defaults, validation errors that name the field, the CLI's exit codes."""

import subprocess
import sys

import pytest

from gatenav.cli import main
from gatenav.config import DEFAULT_CONFIG, ConfigError, config_from_dict, load_config


def test_default_config_loads_and_picks_sitl():
    cfg = load_config(DEFAULT_CONFIG)
    assert cfg.backend == "sitl"
    assert cfg.mission.takeoff_height_m == 1.0
    assert cfg.sitl.firmware.roll_rate.kp == 250.0  # platform_defaults_cf2.h


@pytest.mark.parametrize(
    "data, field, hint",
    [
        ({"sitl": {"physics": {"rate_hz": "fast"}}}, "sitl.physics.rate_hz", "valid number"),
        ({"sitl": {"sensorz": {}}}, "sitl.sensorz", "allowed: aideck_wifi, battery, crash_speed_mps"),
        ({"sitl": {"sensors": {"tof": {"range": 4}}}}, "sitl.sensors.tof.range", "allowed: max_range_m"),
        ({"backend": "gazebo"}, "backend", "allowed: sitl"),
        ({"sitl": {"vehicle": {"bare_mass_kg": -0.01}}}, "sitl.vehicle.bare_mass_kg", "greater than 0"),
        ({"mission": {"script": [{"name": "x", "duration_s": 1, "vz": 1}]}}, "mission.script.0.vz", "unknown key"),
        # checked against the mission and detector registries, not a list of the config's own
        ({"mission": {"kind": "nope"}}, "mission.kind", "unknown mission kind 'nope' (allowed: scripted, gates)"),
        ({"sitl": {"gap8": {"detector": "yolo"}}}, "sitl.gap8.detector",
         "unknown detector 'yolo' (allowed: oracle, frontnet, cnn, fcnn, crupi, dummy, frontnet_hm)"),
    ],
)
def test_bad_config_is_one_line_naming_the_field(data, field, hint):
    with pytest.raises(ConfigError) as err:
        config_from_dict(data, "bad.yaml")
    msg = str(err.value)
    assert "\n" not in msg
    assert f"{field}:" in msg
    assert hint in msg
    assert "bad.yaml" in msg


def test_bad_yaml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("sitl: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")


def test_overrides_use_dotted_keys():
    cfg = load_config(DEFAULT_CONFIG, {"sitl.world": "empty_room", "seed": 7})
    assert cfg.sitl.world == "empty_room" and cfg.seed == 7


def test_cli_config_check_exit_codes(tmp_path, capsys):
    assert main(["config", "check", "--config", str(DEFAULT_CONFIG)]) == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("backend: sitl\nsitl:\n  physics:\n    rate_hz: fast\n")
    assert main(["config", "check", "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "sitl.physics.rate_hz" in err


def _command_paths(parser, prefix=()):
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield prefix + (name,)
                yield from _command_paths(sub, prefix + (name,))


def test_every_subcommand_has_help(capsys):
    """Walks the real parser, so a new subcommand without help fails here."""
    from gatenav.cli import build_parser, main

    paths = [()] + list(_command_paths(build_parser()))
    assert ("uart", "sniff") in paths and ("fly",) in paths
    for path in paths:
        with pytest.raises(SystemExit) as ex:
            main([*path, "--help"])
        assert ex.value.code == 0, path
        out = capsys.readouterr().out
        assert out.startswith("usage: gatenav"), path
        assert len(out.splitlines()) > 3, path
    r = subprocess.run([sys.executable, "-m", "gatenav.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "usage: gatenav" in r.stdout


def test_a_network_detector_without_rendered_pixels_is_refused():
    with pytest.raises(ConfigError, match=r"sitl\.gap8\.detector: 'cnn' looks at pixels"):
        load_config(None, {"sitl.gap8.detector": "cnn", "sitl.sensors.camera.render": False})
    cfg = load_config(None, {"sitl.gap8.detector": "oracle", "sitl.sensors.camera.render": False})
    assert cfg.sitl.gap8.detector == "oracle"


def test_an_inverted_ibvs_lateral_band_is_refused():
    with pytest.raises(ConfigError, match=r"control\.ibvs\.lateral_none_beyond_m: 1\.0 must be at least lateral_full_within_m"):
        load_config(None, {"control.ibvs.lateral_none_beyond_m": 1.0})
    cfg = load_config(None, {"control.ibvs.lateral_full_within_m": 9.0, "control.ibvs.lateral_none_beyond_m": 9.0})
    assert cfg.control.ibvs.lateral_full_within_m == 9.0  # equal: the 4-DOF law out to 9 m


def test_config_show_prints_every_default_including_the_registry_checked_fields(capsys):
    assert main(["config", "show"]) == 0
    out = capsys.readouterr().out
    import yaml

    shown = yaml.safe_load(out)
    assert shown["mission"]["kind"] == "gates" and shown["sitl"]["gap8"]["detector"] == "cnn"  # configs/sitl.yaml
    assert shown == load_config(DEFAULT_CONFIG).model_dump(mode="json")
    assert main(["config", "show", "--config", str(DEFAULT_CONFIG.parent / "scripted.yaml")]) == 0
    assert yaml.safe_load(capsys.readouterr().out)["sitl"]["gap8"]["detector"] == "oracle"  # the field's default


def test_a_section_given_in_part_keeps_the_defaults_of_the_rest():
    """Field by field over the defaults, the field's own default included: PidGains has no kp of
    its own, sitl.firmware.pos_z's default has 2.0."""
    cfg = load_config(None, {"sitl.firmware.pos_z.ki": 0.0})
    assert (cfg.sitl.firmware.pos_z.kp, cfg.sitl.firmware.pos_z.ki) == (2.0, 0.0)
    assert cfg.sitl.firmware.roll_rate.kp == 250.0 and cfg.sitl.gap8.detector == "cnn"  # the rest as before
    cfg = config_from_dict({"sitl": {"firmware": {"roll_rate": {"kd": 1.0}}}})
    assert (cfg.sitl.firmware.roll_rate.kp, cfg.sitl.firmware.roll_rate.i_limit) == (250.0, 33.3)


def test_cross_field_errors_name_the_field_they_blame():
    with pytest.raises(ConfigError, match=r"^config error in <dict>: mission\.gates\.min_height_m: 2\.0 m is above"):
        config_from_dict({"mission": {"gates": {"min_height_m": 2.0}}})
    with pytest.raises(ConfigError, match=r": sitl\.firmware\.position_rate_hz: 77 Hz must divide"):
        config_from_dict({"sitl": {"firmware": {"position_rate_hz": 77}}})
    with pytest.raises(ConfigError, match=r": sitl\.sensors\.camera\.crop_size: \[400, 100\] does not fit"):
        config_from_dict({"sitl": {"sensors": {"camera": {"crop_size": [400, 100]}}}})


def test_numbers_are_finite_unless_infinity_means_no_limit():
    import math

    for key in ("mission.gates.turn_deg", "sitl.start.yaw_deg", "control.ibvs.gain", "sitl.vehicle.pwm2rpm_scale"):
        for bad in (math.nan, math.inf):
            with pytest.raises(ConfigError, match=rf"{key.replace('.', r'[.]')}: Input should be a finite number"):
                load_config(None, {key: bad})
    cfg = load_config(None, {"mission.gates.duration_s": math.inf, "control.ibvs.max_jump_px": math.inf})
    assert math.isinf(cfg.mission.gates.duration_s) and math.isinf(cfg.control.ibvs.max_jump_px)
    with pytest.raises(ConfigError, match="mission.gates.duration_s: Input should be greater than 0"):
        load_config(None, {"mission.gates.duration_s": math.nan})  # NaN means nothing, even there


def test_a_key_given_twice_is_refused(tmp_path):
    dup = tmp_path / "dup.yaml"
    dup.write_text("sitl:\n  world: two_gates\n  world: empty_room\n")
    with pytest.raises(ConfigError, match=r"dup\.yaml: not valid YAML \(line 3: duplicate key 'world'\)"):
        load_config(dup)
