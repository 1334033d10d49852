"""cqtd.calibration: the shipped files load; every bad file is a CalibrationError naming file and key."""

import math
import os
import shutil

import numpy as np
import pytest
import yaml

from cqtd.calibration import (DEFAULT_CALIBRATION_DIR, CalibrationError, TeamGeometry,
                              default_geometry, load_robot_calibration, load_team_config)

SHIPPED = ("team.yaml", "go1_a.yaml", "go1_b.yaml")


@pytest.fixture
def calib_dir(tmp_path):
    """A copy of the shipped calibration folder to spoil."""
    for name in SHIPPED:
        shutil.copy(os.path.join(DEFAULT_CALIBRATION_DIR, name), str(tmp_path / name))
    return tmp_path


def edit(path, change):
    """Load ``path`` as YAML, apply ``change(data)`` in place, dump it back."""
    with open(str(path)) as f:
        data = yaml.safe_load(f)
    change(data)
    with open(str(path), "w") as f:
        yaml.safe_dump(data, f)


def test_shipped_files_load():
    for name in ("go1_a", "go1_b"):
        robot = load_robot_calibration(os.path.join(DEFAULT_CALIBRATION_DIR, name + ".yaml"))
        assert robot.name == name
        assert robot.velocity_limits.v_x_max > robot.velocity_limits.v_y_max
    team = load_team_config(os.path.join(DEFAULT_CALIBRATION_DIR, "team.yaml"))
    assert tuple(team.robots) == ("go1_a", "go1_b")
    assert team.payload.max_relative_yaw_deg is None


def test_default_geometry_is_spec_2():
    g = default_geometry()
    assert g.robot_names == ("go1_a", "go1_b")
    np.testing.assert_allclose(g.footprint_length, [0.65, 0.65])
    np.testing.assert_allclose(g.footprint_width, [0.30, 0.30])
    np.testing.assert_allclose(g.mount_height, [0.42, 0.42])
    np.testing.assert_allclose(g.step_height, [0.12, 0.12])
    np.testing.assert_allclose(g.velocity_limits, [[0.5, 0.25, 0.5], [0.5, 0.25, 0.5]])
    assert g.mount_distance == pytest.approx(1.20)
    assert g.overhang == pytest.approx(0.10)
    assert g.payload_width == pytest.approx(0.30)
    assert g.clearance == pytest.approx(0.03)
    assert g.distance_tolerance == pytest.approx(0.03)
    assert g.max_pitch == pytest.approx(math.radians(25.0))
    assert g.max_relative_yaw is None
    assert g.max_speed == pytest.approx(0.5)


def test_copy_loads_like_the_shipped_folder(calib_dir):
    g = TeamGeometry.load(str(calib_dir))
    np.testing.assert_array_equal(g.velocity_limits, default_geometry().velocity_limits)


def test_per_robot_values_reach_the_geometry(calib_dir):
    def slower(d):
        d["velocity_limits"]["v_x_max"] = 0.4
        d["mount_height"] = 0.40
    edit(calib_dir / "go1_b.yaml", slower)
    edit(calib_dir / "team.yaml", lambda d: d["payload"].update(max_relative_yaw_deg=45.0))
    g = TeamGeometry.load(str(calib_dir))
    np.testing.assert_allclose(g.velocity_limits[:, 0], [0.5, 0.4])
    np.testing.assert_allclose(g.mount_height, [0.42, 0.40])
    assert g.max_relative_yaw == pytest.approx(math.radians(45.0))
    assert g.max_speed == pytest.approx(0.4)


def _del(section, key):
    def change(d):
        del (d[section] if section else d)[key]
    return change


def _set(section, key, value):
    def change(d):
        (d[section] if section else d)[key] = value
    return change


@pytest.mark.parametrize("change, key, words", [
    (_del("velocity_limits", "v_x_max"), "velocity_limits.v_x_max", "missing"),
    (_del(None, "step_height"), "step_height", "missing"),
    (_set(None, "colour", "red"), "colour", "unknown"),
    (_set("footprint", "height", 0.3), "footprint.height", "unknown"),
    (_set(None, "mount_height", "high"), "mount_height", ""),
    (_set("velocity_limits", "omega_max", "fast"), "velocity_limits.omega_max", ""),
    (_set("velocity_limits", "v_x_max", -0.5), "velocity_limits.v_x_max", ""),
    (_set("acceleration_limits", "a_y_max", 0.0), "acceleration_limits.a_y_max", ""),
    (_set(None, "step_height", 1.5), "step_height", ""),
    (_set("velocity_limits", "v_y_max", 0.5), "velocity_limits", "v_y_max"),
    (_set("velocity_limits", "v_y_max", 0.6), "velocity_limits", "v_y_max"),
])
def test_bad_robot_file_names_file_and_key(calib_dir, change, key, words):
    path = calib_dir / "go1_a.yaml"
    edit(path, change)
    with pytest.raises(CalibrationError) as err:
        load_robot_calibration(str(path))
    msg = str(err.value)
    assert str(path) in msg
    assert "'%s'" % key in msg
    assert words in msg
    with pytest.raises(CalibrationError) as err2:       # the team loader reports it alike
        TeamGeometry.load(str(calib_dir))
    assert str(path) in str(err2.value) and "'%s'" % key in str(err2.value)


@pytest.mark.parametrize("change, key", [
    (_del("payload", "mount_distance"), "payload.mount_distance"),
    (_set("payload", "colour", "red"), "payload.colour"),
    (_set("payload", "max_pitch_deg", "steep"), "payload.max_pitch_deg"),
    (_set("payload", "distance_tolerance", -0.03), "payload.distance_tolerance"),
    (_set("payload", "max_pitch_deg", 90.0), "payload.max_pitch_deg"),
    (_set(None, "robots", ["go1_a"]), "robots"),
    (_del(None, "payload"), "payload"),
])
def test_bad_team_file_names_file_and_key(calib_dir, change, key):
    path = calib_dir / "team.yaml"
    edit(path, change)
    with pytest.raises(CalibrationError) as err:
        load_team_config(str(path))
    assert str(path) in str(err.value)
    assert key in str(err.value)


@pytest.mark.parametrize("name", ["team.yaml", "go1_b.yaml"])
def test_invalid_yaml(calib_dir, name):
    path = calib_dir / name
    path.write_text("name: [go1_b,\n  velocity_limits: {v_x_max: 0.5\n")
    with pytest.raises(CalibrationError) as err:
        TeamGeometry.load(str(calib_dir))
    assert str(path) in str(err.value)
    assert "YAML" in str(err.value)


def test_top_level_not_a_mapping(calib_dir):
    path = calib_dir / "go1_a.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(CalibrationError) as err:
        load_robot_calibration(str(path))
    assert str(path) in str(err.value)


def test_missing_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with pytest.raises(CalibrationError) as err:
        load_robot_calibration(str(path))
    assert str(path) in str(err.value)


def test_missing_robot_file(calib_dir):
    os.remove(str(calib_dir / "go1_b.yaml"))
    with pytest.raises(CalibrationError) as err:
        TeamGeometry.load(str(calib_dir))
    assert "go1_b.yaml" in str(err.value)


def test_robot_name_disagrees_with_team(calib_dir):
    path = calib_dir / "go1_b.yaml"
    edit(path, _set(None, "name", "go1_c"))
    assert load_robot_calibration(str(path)).name == "go1_c"    # valid on its own
    with pytest.raises(CalibrationError) as err:
        TeamGeometry.load(str(calib_dir))
    msg = str(err.value)
    assert str(path) in msg
    assert "'name'" in msg
    assert "go1_c" in msg and "go1_b" in msg


def test_calibration_error_is_a_value_error():
    assert issubclass(CalibrationError, ValueError)


def test_team_robot_is_the_one_way_a_node_finds_its_robot(tmp_path):
    import shutil

    from cqtd.calibration import CalibrationError, team_robot

    a, b = team_robot("", "go1_a"), team_robot("", "go1_b")
    assert (a.index, b.index) == (0, 1) and a.calibration.name == "go1_a"
    with pytest.raises(CalibrationError, match="not in the team"):
        team_robot("", "go1_c")
    # the order of team.yaml makes robot 1: swapped, go1_b is robot 1
    for f in os.listdir(DEFAULT_CALIBRATION_DIR):
        shutil.copy(os.path.join(DEFAULT_CALIBRATION_DIR, f), tmp_path / f)
    team = (tmp_path / "team.yaml").read_text().replace("robots: [go1_a, go1_b]",
                                                        "robots: [go1_b, go1_a]")
    (tmp_path / "team.yaml").write_text(team)
    assert team_robot(str(tmp_path), "go1_b").index == 0
