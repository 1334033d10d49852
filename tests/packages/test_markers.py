"""tests/conftest.py's markers on a small test tree of its own (the shipped conftest.py and
pyproject.toml copied beside it): a file gets the same markers flat or three folders deep, and a
misspelt marker is an error (--strict-markers)."""
import shutil
import subprocess
import sys

from repo_paths import ROOT, TESTS

FILES = {
    "test_flat_core.py": "def test_plain():\n    pass\n",
    "deep/er/still/test_deep_ros.py": "from ros_harness import REPO\n\n\ndef test_harness():\n"
                                      "    assert REPO\n",
    "some/test_learning.py": "def test_late_import():\n    import cqtd.learning.dataset  # noqa\n",
    "some/where/test_calibrate.py": "def test_recovers_the_mocks_parameters_from_a_recorded_run():"
                                    "\n    pass\n\n\ndef test_other():\n    pass\n",
    "planners/test_planners.py": "import pytest\n\n\n@pytest.mark.parametrize('name', "
                                 "['astar', 'cqtd'])\ndef test_contract(name):\n    pass\n",
    "helpers/ros_harness.py": "REPO = 'a constant: no module of its own'\n",
}


def run(root, marks: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p",
                           "no:cacheprovider", "-m", marks], cwd=str(root),
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                          universal_newlines=True, timeout=120)


def collected(root, marks: str):
    """(exit status, the collected tests' ids without their folders) of ``-m marks``."""
    out = run(root, marks)
    return out.returncode, sorted(line.split("/")[-1] for line in out.stdout.splitlines()
                                  if "::" in line)


def tree(tmp_path):
    (tmp_path / "tests").mkdir()
    shutil.copy(str(ROOT / "pyproject.toml"), str(tmp_path / "pyproject.toml"))
    shutil.copy(str(TESTS / "conftest.py"), str(tmp_path / "tests" / "conftest.py"))
    for name, text in FILES.items():
        path = tmp_path / "tests" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return tmp_path


def test_markers_come_from_what_a_module_uses_not_its_folder(tmp_path):
    root = tree(tmp_path)
    assert collected(root, "core") == (0, [
        "test_calibrate.py::test_other",
        "test_calibrate.py::test_recovers_the_mocks_parameters_from_a_recorded_run",
        "test_flat_core.py::test_plain", "test_learning.py::test_late_import",
        "test_planners.py::test_contract[astar]", "test_planners.py::test_contract[cqtd]"])
    # imported from the harness, a str constant: still ros (it was core before, issue 21)
    assert collected(root, "ros") == (0, ["test_deep_ros.py::test_harness"])
    assert collected(root, "torch") == (0, ["test_learning.py::test_late_import",
                                            "test_planners.py::test_contract[cqtd]"])
    assert collected(root, "slow") == (
        0, ["test_calibrate.py::test_recovers_the_mocks_parameters_from_a_recorded_run"])


def test_a_misspelt_marker_is_an_error(tmp_path):
    root = tree(tmp_path)
    (root / "tests" / "test_typo.py").write_text(
        "import pytest\n\n\n@pytest.mark.slwo\ndef test_typo():\n    pass\n")
    out = run(root, "core")
    assert out.returncode != 0 and "'slwo' not found in `markers`" in out.stdout, out.stdout
