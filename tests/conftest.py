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


@pytest.fixture(scope="session")
def ros_master(ros_dirs_in_tmp):
    """One real roscore for the whole session (rospy can join one master per process), and this
    test process joined to it as a node. Tests start their nodes with ``ros_master.start_node``
    in their own namespace and stop them at the end (``stop_node``)."""
    import rospy

    from ros_harness import RosMaster

    master = RosMaster(str(ros_dirs_in_tmp))
    rospy.init_node("pytest", anonymous=True, disable_signals=True)
    yield master
    rospy.signal_shutdown("tests done")
    master.shutdown()
