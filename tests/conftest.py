"""Fixtures shared by every test."""
import pytest


@pytest.fixture(scope="session", autouse=True)
def ros_dirs_in_tmp(tmp_path_factory):
    """Point ROS_HOME and ROS_LOG_DIR at a session temporary folder, so runs leave nothing in $HOME.

    Yields the folder (a `pathlib.Path`); `ros_home/` and `ros_log/` inside it are created by ROS.
    """
    root = tmp_path_factory.mktemp("ros")
    patch = pytest.MonkeyPatch()
    patch.setenv("ROS_HOME", str(root / "ros_home"))
    patch.setenv("ROS_LOG_DIR", str(root / "ros_log"))
    yield root
    patch.undo()


@pytest.fixture(scope="session")
def geom():
    """The shipped team geometry (calibration/team.yaml, go1_a.yaml, go1_b.yaml)."""
    from cqtd.calibration import default_geometry

    return default_geometry()
