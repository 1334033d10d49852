"""The core package `cqtd` never imports ROS: nodes adapt it, it knows nothing of them (STYLE.md)."""
import ast
from typing import List, Tuple

import pytest

from repo_paths import ROOT

CORE = ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "src" / "cqtd"

# Top-level module names that belong to ROS; any `*_msgs` / `*_srvs` module does too.
ROS_MODULES = frozenset({
    "rospy", "roslib", "rosgraph", "rosbag", "genpy", "tf", "tf2_ros", "tf2_py",
    "actionlib", "message_filters", "roslaunch", "rostest",
})
ROS_SUFFIXES = ("_msgs", "_srvs")


def is_ros_module(name: str) -> bool:
    """True if the dotted module `name` belongs to ROS (judged by its top-level name)."""
    top = name.split(".")[0]
    return top in ROS_MODULES or top.endswith(ROS_SUFFIXES)


def ros_imports(source: str, filename: str = "<string>") -> List[Tuple[int, str]]:
    """(line, module) of every ROS import in `source`: import statements (relative ones excluded)
    and `importlib.import_module("...")` / `__import__("...")` calls with a literal name."""
    found = []
    for node in ast.walk(ast.parse(source, filename=filename)):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            names = [node.module] if node.level == 0 and node.module else []
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            is_import = called in ("import_module", "__import__")
            names = [node.args[0].value] if is_import and isinstance(node.args[0].value, str) else []
        else:
            continue
        found.extend((node.lineno, name) for name in names if is_ros_module(name))
    return sorted(found)


def test_core_has_python_files():
    assert CORE.is_dir(), "core package missing: {}".format(CORE)
    assert any(CORE.rglob("*.py")), "no .py files under {}".format(CORE)


def test_core_imports_no_ros():
    offenders = []
    for path in sorted(CORE.rglob("*.py")):
        for line, module in ros_imports(path.read_text(encoding="utf-8"), str(path)):
            offenders.append("{}:{}: imports {}".format(path.relative_to(ROOT), line, module))
    assert not offenders, "the core `cqtd` must stay ROS-free:\n" + "\n".join(offenders)


@pytest.mark.parametrize("source, expected", [
    ("import rospy", [(1, "rospy")]),
    ("import numpy\nimport rospy as rp, os", [(2, "rospy")]),
    ("from sensor_msgs.msg import Imu", [(1, "sensor_msgs.msg")]),
    ("from std_srvs.srv import Trigger", [(1, "std_srvs.srv")]),
    ("import tf.transformations", [(1, "tf.transformations")]),
    ("def f():\n    from geometry_msgs.msg import Twist", [(2, "geometry_msgs.msg")]),
    ("import importlib\nimportlib.import_module('rosbag')", [(2, "rosbag")]),
])
def test_checker_flags_ros_imports(source, expected):
    assert ros_imports(source) == expected


@pytest.mark.parametrize("source", [
    "import numpy, torch",
    "from . import rospy_free",
    "from .msgs import Plan",
    "import tfx, rosbags, my_msgs_tools",  # rosbags (pure-Python bag I/O) is no ROS dependency
])
def test_checker_passes_non_ros_imports(source):
    assert ros_imports(source) == []
