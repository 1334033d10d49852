"""Fixtures shared by every test, and the markers each test gets from what its module uses."""
import types

import pytest

#: Modules whose tests launch the whole simulated graph (sim.launch or the demo's mission).
GRAPH_MODULES = {"test_chaos", "test_sim_mission", "test_demo"}
#: A test module that imports any of these (or uses the ros_master fixture) needs ROS 1.
ROS_PREFIXES = ("rospy", "rosbag", "rosgraph", "roslib", "genpy", "actionlib", "cqtd_ros1",
                "std_msgs", "geometry_msgs", "nav_msgs", "sensor_msgs", "diagnostic_msgs",
                "visualization_msgs", "grid_map_msgs", "ros_harness")


def _uses_ros(module) -> bool:
    for value in vars(module).values():
        name = value.__name__ if isinstance(value, types.ModuleType) else \
            getattr(value, "__module__", None) or ""
        if name.split(".")[0] in ROS_PREFIXES:
            return True
    return False


def pytest_collection_modifyitems(items):
    """Mark each test core / ros / graph (pyproject.toml registers them): ``pytest -m core``
    runs the ROS-free core alone."""
    seen = {}
    for item in items:
        module = item.module
        name = module.__name__.rsplit(".", 1)[-1]
        if name not in seen:
            seen[name] = "graph" if name in GRAPH_MODULES else \
                "ros" if _uses_ros(module) else "core"
        kind = seen[name]
        if kind == "core" and "ros_master" in getattr(item, "fixturenames", ()):
            kind = "ros"
        if not any(item.get_closest_marker(k) for k in ("core", "ros", "graph")):
            item.add_marker(getattr(pytest.mark, kind))   # a module's own pytestmark wins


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
