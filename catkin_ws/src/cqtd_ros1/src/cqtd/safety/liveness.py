"""Liveness of the command chain: which supervised nodes are alive, silent or restarted.

Every node between the planner and CHAMP's ``cmd_vel`` (bridge, watchdog, EKF, tracker, mux,
planner) sends a heartbeat from its own control loop (``cqtd_ros1.heartbeat``). ``Liveness``
keeps, per expected node, when its last beat arrived and which process instance sent it:

* a node never heard from is *missing* (start-up: the team is not ready),
* a node whose heartbeat connection closed is *lost*: its process died (the operating system
  closes a killed process's sockets at once, so a SIGKILL is seen within milliseconds),
* a node whose last beat is older than ``timeout`` is *silent* (it hangs or starves, or its
  machine went away without closing the connection),
* a beat from a new instance means the node *restarted* (it was respawned: it starts at zero).
  A restart is an event, not a state: ``take_restarts`` hands each one over once, and the
  monitor latches a STOP for it (the team moves again after an operator's ``clear_stop``).

The payload monitor turns each of these into a STOP reason that names the node. Time is an
argument (``now``, s, the receiver's clock); nothing here reads a clock.
"""

from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

from pydantic import Field

from cqtd.config import StrictModel


class LivenessConfig(StrictModel):
    """Which nodes the payload monitor supervises (config/safety.yaml ``liveness``)."""

    timeout: float = Field(0.5, gt=0.0, le=10.0,
                           description="s, a heartbeat older than this: the node is silent")
    robot_nodes: List[str] = Field(
        ["champ_bridge", "cmd_watchdog", "pose_ekf", "tracker", "cmd_mux"],
        description="node names supervised in each robot's namespace")
    team_nodes: List[str] = Field(["team_planner"],
                                  description="node names supervised beside the monitor")
    warn_nodes: List[str] = Field([], description="node names beside the monitor whose loss "
                                  "is a WARN diagnostic, not a STOP (the trial logger)")


@dataclass(frozen=True)
class NodeFault:
    """One supervised node that is not alive.

    Attributes:
        node: its full name.
        kind: "missing" (never heard), "lost" (its connection closed) or "silent" (beats
            stopped).
        age: s since its last beat (inf if never).
    """

    node: str
    kind: str
    age: float

    def describe(self) -> str:
        if self.kind == "missing":
            return "node %s not running (no heartbeat yet)" % self.node
        if self.kind == "lost":
            return "node %s died (its heartbeat connection closed)" % self.node
        return "node %s silent for %.2f s (died or hangs)" % (self.node, self.age)


class Liveness:
    """Heartbeat book-keeping for a fixed set of node names.

    Args:
        nodes: the full names of the supervised nodes.
        timeout: s, a beat older than this makes the node silent.
    """

    def __init__(self, nodes: Sequence[str], timeout: float) -> None:
        if timeout <= 0:
            raise ValueError("liveness timeout must be positive, got %r" % timeout)
        self.nodes: Tuple[str, ...] = tuple(nodes)
        self.timeout = float(timeout)
        self._last: Dict[str, Tuple[float, str]] = {}
        self._restarts: List[str] = []
        self._lost: Dict[str, float] = {}

    def beat(self, node: str, instance: str, now: float) -> bool:
        """Record a heartbeat received at ``now``; True if it is a new instance of a node that
        was already running (a restart). Beats of unsupervised nodes are ignored (False)."""
        if node not in self.nodes:
            return False
        prev = self._last.get(node)
        self._last[node] = (float(now), instance)
        self._lost.pop(node, None)
        if prev is not None and prev[1] != instance:
            self._restarts.append(node)
            return True
        return False

    def connection(self, node: str, connected: bool, now: float) -> None:
        """The state of the heartbeat connection from ``node`` at ``now``: a node that was
        heard and is no longer connected is lost until it beats again (a respawn)."""
        if node in self._last and not connected and node not in self._lost:
            self._lost[node] = float(now)

    def take_restarts(self) -> List[str]:
        """The nodes that restarted since the last call (each restart reported once)."""
        names, self._restarts = self._restarts, []
        return names

    def age(self, node: str, now: float) -> float:
        last = self._last.get(node)
        return float("inf") if last is None else now - last[0]

    def all_seen(self) -> bool:
        return all(n in self._last for n in self.nodes)

    def faults(self, now: float) -> List[NodeFault]:
        """The supervised nodes that are missing, lost or silent at ``now`` (s)."""
        out = []
        for node in self.nodes:
            last: Optional[Tuple[float, str]] = self._last.get(node)
            if last is None:
                out.append(NodeFault(node, "missing", float("inf")))
            elif node in self._lost:
                out.append(NodeFault(node, "lost", now - last[0]))
            elif now - last[0] > self.timeout:
                out.append(NodeFault(node, "silent", now - last[0]))
        return out
