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
