"""The catkin packages are well-formed and their devel space exposes their Python packages."""
import importlib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

from repo_paths import ROOT

CATKIN_SRC = ROOT / "catkin_ws" / "src"
DEVEL = ROOT / "catkin_ws" / "devel"
PACKAGES = ("cqtd_ros1", "go1_champ_bridge")


@pytest.mark.parametrize("name", PACKAGES)
def test_package_xml_is_format_3_and_named_after_its_folder(name):
    root = ET.parse(str(CATKIN_SRC / name / "package.xml")).getroot()
    assert root.tag == "package"
    assert root.get("format") == "3"
    assert root.findtext("name") == name
    assert root.findtext("buildtool_depend") == "catkin"


@pytest.mark.parametrize("name", PACKAGES)
def test_package_xml_passes_catkin_pkg_validation(name):
    parsed = parse_package(str(CATKIN_SRC / name))  # raises on an invalid manifest
    parsed.validate()
    assert parsed.package_format == 3


@pytest.mark.parametrize("name", PACKAGES)
def test_devel_space_provides_python_package(name):
    """catkin_make put a relay for the package into devel/ (run_tests.sh sources its setup.bash)."""
    module = importlib.import_module(name)
    where = Path(module.__file__).resolve()
    assert DEVEL.resolve() in where.parents, (
        "{} was imported from {}, not from the catkin devel space; build the workspace and source "
        "catkin_ws/devel/setup.bash (scripts/run_tests.sh does both)".format(name, where))


#: Top-level Python modules that are ROS packages (catkin package name); the core ``cqtd`` ships
#: inside cqtd_ros1.
ROS_MODULES = {"rospy": "rospy", "rosgraph": "rosgraph", "rosbag": "rosbag", "tf2_ros": "tf2_ros",
               "actionlib": "actionlib", "cqtd": "cqtd_ros1", "cqtd_ros1": "cqtd_ros1",
               "go1_champ_bridge": "go1_champ_bridge"}
#: Imported when installed, not needed (cqtd_ros1.gridmap decodes a GridMap without it).
OPTIONAL = {"grid_map_msgs"}


def _ros_imports(package: str):
    """The ROS packages a package's nodes and Python modules import (any *_msgs / *_srvs too)."""
    import ast

    base = CATKIN_SRC / package
    files = [p for p in (base / "nodes").iterdir() if p.is_file()]
    files += list((base / "src" / package).rglob("*.py"))
    found = {}
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module] if isinstance(node, ast.ImportFrom) and node.module
                     and node.level == 0 else [])
            for name in names:
                top = name.split(".")[0]
                pkg = ROS_MODULES.get(top) or (top if top.endswith(("_msgs", "_srvs")) else None)
                if pkg is not None:
                    found.setdefault(pkg, path.name)
    return found


@pytest.mark.parametrize("name", PACKAGES)
def test_every_ros_package_imported_is_declared(name):
    """A package that imports another at run time says so in package.xml (go1_champ_bridge's
    nodes run on cqtd_ros1.node, .params, .heartbeat and the core)."""
    parsed = parse_package(str(CATKIN_SRC / name))
    declared = {d.name for d in parsed.exec_depends + parsed.build_export_depends}
    missing = {pkg: where for pkg, where in _ros_imports(name).items()
               if pkg != name and pkg not in declared and pkg not in OPTIONAL}
    assert not missing, "%s/package.xml lacks <exec_depend> for %s" % (name, missing)


def test_the_shared_node_library_is_the_one_both_packages_use():
    """cqtd_ros1.node holds the diagnostics publisher and zero-on-shutdown; no node publishes
    /diagnostics or registers zero commands by hand."""
    for package in PACKAGES:
        for path in (CATKIN_SRC / package / "nodes").iterdir():
            if not path.is_file():
                continue
            text = path.read_text()
            assert 'Publisher("/diagnostics"' not in text, path
            assert "DiagnosticArray" not in text, path
            assert "class Diagnostics" not in text, path
