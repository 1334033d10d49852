"""Where the repository's folders are, for a test in any folder under tests/ (the test tree's
depth is no test's concern): ``from repo_paths import ROOT``."""
from pathlib import Path

#: tests/helpers/ (this folder: on sys.path for every test, via tests/conftest.py)
HELPERS = Path(__file__).resolve().parent
#: tests/
TESTS = HELPERS.parent
#: the repository's root
ROOT = TESTS.parent
#: tests/fixtures/ (data files shared by tests)
FIXTURES = TESTS / "fixtures"
