"""cqtd.safety.liveness: missing, silent and restarted nodes, with time as an argument."""

import pytest

from cqtd.safety.liveness import Liveness

NODES = ("/go1_a/champ_bridge", "/go1_a/tracker", "/team/team_planner")


def test_missing_until_the_first_beat_then_alive():
    live = Liveness(NODES, 0.2)
    assert [f.kind for f in live.faults(0.0)] == ["missing"] * 3
    assert not live.all_seen()
    for n in NODES:
        live.beat(n, "i1", 0.0)
    assert live.all_seen() and live.faults(0.1) == []


def test_a_node_whose_beats_stop_is_silent_and_named():
    live = Liveness(NODES, 0.2)
    for n in NODES:
        live.beat(n, "i1", 1.0)
    live.beat(NODES[0], "i1", 1.15)
    live.beat(NODES[2], "i1", 1.15)
    assert live.faults(1.19) == []
    faults = live.faults(1.25)          # the tracker's last beat is 0.25 s old
    assert [(f.node, f.kind) for f in faults] == [(NODES[1], "silent")]
    assert "/go1_a/tracker" in faults[0].describe() and "0.25 s" in faults[0].describe()
    live.beat(NODES[1], "i1", 1.3)      # beats again: alive
    assert live.faults(1.3) == []


def test_a_new_instance_is_a_restart_reported_once():
    live = Liveness(NODES, 0.2)
    assert not live.beat(NODES[0], "pid1", 0.0)
    assert not live.beat(NODES[0], "pid1", 0.05)
    assert live.beat(NODES[0], "pid2", 3.0)
    assert live.take_restarts() == [NODES[0]]
    assert live.take_restarts() == []


def test_unsupervised_nodes_are_ignored_and_timeout_must_be_positive():
    live = Liveness(NODES, 0.2)
    assert not live.beat("/somebody/else", "x", 0.0)
    assert len(live.faults(0.0)) == 3
    with pytest.raises(ValueError):
        Liveness(NODES, 0.0)


def test_a_closed_connection_is_a_lost_node_until_it_beats_again():
    live = Liveness(NODES, 0.5)
    live.connection(NODES[0], False, 0.0)          # never heard: still only missing
    assert [f.kind for f in live.faults(0.0)][0] == "missing"
    for n in NODES:
        live.beat(n, "i1", 1.0)
    live.connection(NODES[0], True, 1.01)
    assert live.faults(1.01) == []
    live.connection(NODES[0], False, 1.02)         # its process died: seen at once
    faults = live.faults(1.02)
    assert [(f.node, f.kind) for f in faults] == [(NODES[0], "lost")]
    assert "died" in faults[0].describe()
    live.beat(NODES[0], "i2", 1.4)                 # respawned
    assert live.faults(1.4) == [] and live.take_restarts() == [NODES[0]]
