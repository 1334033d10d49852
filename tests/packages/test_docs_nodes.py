"""docs/nodes.md's parameter tables against the nodes' config models (cqtd.docs_nodes)."""

import pytest

from cqtd import docs_nodes
from cqtd.docs_nodes import NODES, NodeParams, check, config_problems, main, write

from repo_paths import ROOT

#: Node scripts without private params of their own (their page would have no table).
NO_PARAMS = {"preflight_node": "runs cqtd_ros1.preflight with command-line arguments (docs/cli.md)"}


@pytest.fixture(scope="module")
def nodes_md() -> str:
    return docs_nodes.NODES_MD.read_text()


def _replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def test_every_table_matches_its_model(nodes_md):
    problems = check(nodes_md)
    assert problems == [], "\n".join(problems) + "\n(python -m cqtd.docs_nodes --write " \
                                                 "regenerates the tables)"


def test_every_node_script_has_a_table():
    scripts = {p.name for p in (ROOT / "catkin_ws" / "src").glob("*/nodes/*") if p.is_file()}
    documented = {p.node for p in NODES}
    assert scripts - documented == set(NO_PARAMS), sorted(scripts - documented)
    assert documented <= scripts


def test_a_changed_default_is_named(nodes_md):
    text = _replace_once(nodes_md, "| `progress_timeout` | float | `0.3` |",
                         "| `progress_timeout` | float | `0.4` |")
    assert check(text) == ["tracker_node: parameter `progress_timeout`: docs/nodes.md says "
                           "default '0.4', the code '0.3'"]


def test_a_changed_range_or_type_is_named(nodes_md):
    text = _replace_once(nodes_md, "| `slow_scale` | float | `0.5` | (0, 1] |",
                         "| `slow_scale` | int | `0.5` | [0, 1] |")
    problems = check(text)
    assert len(problems) == 2 and all("cmd_mux_node: parameter `slow_scale`" in p
                                      for p in problems), problems


def test_a_missing_and_an_extra_key_are_named(nodes_md):
    # what a rename of the model's key (pose_stale_s -> pose_age) looks like to the check
    text = _replace_once(nodes_md, "| `pose_stale_s` | float | `0.5` | (0, 10] |",
                         "| `pose_age` | float | `0.5` | (0, 10] |")
    assert check(text) == [
        "team_teleop_node: parameter `pose_stale_s` (default 0.5) is missing from docs/nodes.md",
        "team_teleop_node: docs/nodes.md documents `pose_age`, which is not one of its "
        "parameters"]


def test_a_node_without_a_table_is_named(nodes_md):
    text = _replace_once(nodes_md, "<!-- params: sim_payload_node -->",
                         "<!-- params: sim_payload_nod -->")
    problems = check(text)
    assert "sim_payload_node: docs/nodes.md has no params table (<!-- params: " \
           "sim_payload_node -->)" in problems
    assert any(p.startswith("sim_payload_nod: ") for p in problems)


def test_the_trial_loggers_defaults_are_compared(nodes_md):
    text = _replace_once(nodes_md, "| `log_dir` | str | `~/cqtd_trials` |",
                         "| `log_dir` | str | `~/trials` |")
    assert check(text) == ["trial_logger_node: parameter `log_dir`: docs/nodes.md says default "
                           "'~/trials', the code '~/cqtd_trials'"]


def test_a_shipped_yaml_off_the_default_is_named(tmp_path):
    shipped = tmp_path / "tracker.yaml"
    shipped.write_text("rate: 40.0\ngains:\n  kp_x: 1.0\n")
    params = NodeParams("tracker_node", "cqtd.tracking.controller:TrackerNodeConfig",
                        str(shipped))
    problems = config_problems(params)
    assert len(problems) == 1 and "sets `rate` to 40.0, the model's default is 30.0" in \
        problems[0], problems
    shipped.write_text("rate: 40.0\nunknown_key: 1\n")
    assert "not valid for its model" in config_problems(params)[0]


def test_write_restores_a_row_and_keeps_the_meanings(nodes_md):
    assert write(nodes_md) == nodes_md          # the committed file is what --write writes
    row = next(ln for ln in nodes_md.splitlines() if ln.startswith("| `sim/seed` |"))
    text = _replace_once(nodes_md, row + "\n", "")
    restored = write(text)
    assert check(restored) == []
    assert "| `sim/seed` | int | `0` | >= 0 |" in restored


def test_cli_exit_status(tmp_path, nodes_md, capsys):
    good = tmp_path / "nodes.md"
    good.write_text(nodes_md)
    assert main(["--check", "--file", str(good)]) == 0
    good.write_text(nodes_md.replace("| `rate` | float | `30.0` |", "| `rate` | float | `3.0` |"))
    assert main(["--check", "--file", str(good)]) == 1
    assert "parameter `rate`" in capsys.readouterr().out
    assert main(["--write", "--file", str(good)]) == 0
    assert good.read_text() == nodes_md
