"""Fixtures shared by every test, and the markers each test gets from what its module uses.

The markers depend on a module's name and imports only, never on its folder: a test file
anywhere under tests/ gets the same ones (tests/README.md)."""
import ast
import types
from typing import Dict, Iterator, Optional, Set

import pytest

#: Modules whose tests launch the whole simulated graph (sim.launch or the demo's mission).
GRAPH_MODULES = {"test_chaos", "test_sim_mission", "test_demo"}
#: A test module that imports any of these (or uses the ros_master fixture) needs ROS 1.
ROS_PREFIXES = ("rospy", "rosbag", "rosgraph", "roslib", "genpy", "actionlib", "cqtd_ros1",
                "std_msgs", "geometry_msgs", "nav_msgs", "sensor_msgs", "diagnostic_msgs",
                "visualization_msgs", "grid_map_msgs", "ros_harness")
#: A test module that imports any of these, anywhere in it, needs torch: the learned planners
#: (the diffusion planner, the DQN baseline) and everything under cqtd.learning.
TORCH_PREFIXES = ("torch", "cqtd.learning", "cqtd.planning.diffusion", "cqtd.planning.dqn")
#: The learned planners' names in the registry (make_planner, check_settings import them).
LEARNED_PLANNERS = {"cqtd", "dqn"}
#: Tests that use a learned planner by name without importing it (the registry's settings
#: check, a planner worker, a node or the graph, whose default planner is cqtd): module -> test
#: names (None: all its tests). Besides these, any case whose parameter id is a learned
#: planner's name (test_planners' contract cases [cqtd] and [dqn]). Checked by running
#: ``-m "not torch"`` with torch uninstalled.
RUNS_A_LEARNED_PLANNER: Dict[str, Optional[Set[str]]] = {
    "test_planners": {"test_planner_settings_override_the_config_defaults"},
    "test_progress": {"test_planner_settings_are_checked_with_the_config"},
    "test_planner_worker": {"test_the_shipped_cqtd_planner_runs_in_the_worker",
                            "test_a_1e30_map_fails_clearly_and_the_cqtd_worker_lives",
                            "test_a_missing_cqtd_model_raises_what_make_planner_raises"},
    "test_node_team_planner": None,
    "test_sim_mission": None,
    "test_chaos": {"test_chaos_case_passes"},
}
#: Tests of about 20 s or more here: module -> test names (None: all its tests); a test's
#: parametrized cases share its name. Measured with ``pytest -m core --durations=0`` (none: the
#: longest call 13 s) and ``-m ros --durations=0`` (18-48 s these, then 15 s and less); every
#: whole-graph launch is one (a chaos case or a mission: a minute or more each).
SLOW: Dict[str, Optional[Set[str]]] = {
    "test_calibrate": {"test_recovers_the_mocks_parameters_from_a_recorded_run"},   # 48 s
    "test_ekf_bag_replay": None,                                         # 21-39 s per case
    "test_node_mock_realism": None,                                      # 18 s each
    "test_node_team_planner": {"test_plans_follows_the_clock_and_succeeds"},        # 22 s
    "test_sim_mission": None,
    "test_chaos": {"test_chaos_case_passes"},
}


def _module_prefixes(name: str, prefixes) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def _names_in_namespace(module) -> Iterator[str]:
    """The modules a test module's globals come from (``import x``, ``from x import y``, and
    ``x = pytest.importorskip("x")``)."""
    for value in vars(module).values():
        yield value.__name__ if isinstance(value, types.ModuleType) else \
            getattr(value, "__module__", None) or ""


def _imported_names(module, top_level_only: bool) -> Iterator[str]:
    """The modules a test module's import statements name (read from its source: a constant
    imported from a helper, ``from ros_harness import REPO``, carries no module of its own)."""
    try:
        tree = ast.parse(open(module.__file__, encoding="utf-8").read())
    except (OSError, TypeError, SyntaxError):
        return
    nodes = tree.body if top_level_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module


def _uses_ros(module) -> bool:
    names = list(_names_in_namespace(module)) + list(_imported_names(module, True))
    return any(n.split(".")[0] in ROS_PREFIXES for n in names)


def _uses_torch(module) -> bool:
    names = list(_names_in_namespace(module)) + list(_imported_names(module, False))
    return any(_module_prefixes(n, TORCH_PREFIXES) for n in names)


def _listed(table: Dict[str, Optional[Set[str]]], module_name: str, item) -> bool:
    if module_name not in table:
        return False
    tests = table[module_name]
    return tests is None or getattr(item, "originalname", item.name) in tests


def _runs_a_learned_planner(module_name: str, item) -> bool:
    callspec = getattr(item, "callspec", None)
    ids = set(callspec.id.split("-")) if callspec is not None else set()
    return bool(ids & LEARNED_PLANNERS) or _listed(RUNS_A_LEARNED_PLANNER, module_name, item)


def pytest_collection_modifyitems(items):
    """Mark each test core / ros / graph, and torch and slow (pyproject.toml registers them):
    ``pytest -m core`` runs the ROS-free core alone, ``-m "core and not slow"`` its fast part
    (``make test-fast``), ``-m "not torch"`` all that runs without torch."""
    seen = {}
    for item in items:
        module = item.module
        name = module.__name__.rsplit(".", 1)[-1]
        if name not in seen:
            seen[name] = ("graph" if name in GRAPH_MODULES else
                          "ros" if _uses_ros(module) else "core",
                          _uses_torch(module))
        kind, torch = seen[name]
        if kind == "core" and "ros_master" in getattr(item, "fixturenames", ()):
            kind = "ros"
        if not any(item.get_closest_marker(k) for k in ("core", "ros", "graph")):
            item.add_marker(getattr(pytest.mark, kind))   # a module's own pytestmark wins
        if (torch or _runs_a_learned_planner(name, item)) \
                and not item.get_closest_marker("torch"):
            item.add_marker(pytest.mark.torch)
        if _listed(SLOW, name, item) and not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.slow)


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
