"""What every node of both packages (cqtd_ros1, go1_champ_bridge) shares: its /diagnostics
publisher, zero commands on shutdown, the names it resolves from its namespace, and the
repository root.

- ``Diagnostics``: one ``diagnostic_msgs/DiagnosticArray`` on /diagnostics every ``period`` s
  (the graph's contract: 1 Hz). The node's ``report()`` returns either its own
  ``DiagnosticStatus`` (or a list of them, or None to skip the period), or
  ``(level, message, extra)``, which becomes one status named after the node with the message
  rates (``tick``) and drop counters (``count``) first.
- ``ZeroOnShutdown``: on rospy shutdown (SIGINT, SIGTERM, ``rospy.signal_shutdown``, or the
  interpreter's exit: rospy's own atexit hook shuts it down), or when called, stops the node's
  loop, then publishes zero (a zero ``Twist``, or the message given) on each output a few times
  and waits for the publisher threads to send them before the sockets close. Runs once.
- Names: ``robot_namespace`` (a robot's namespace for a team node), ``parent_namespace``,
  ``namespace_robot`` (the robot a per-robot node serves), ``namespace_frame`` (tf2 frames).
- ``repo_root`` and ``revision`` (``git describe`` of the checkout).
"""

import functools
import math
import os
import subprocess
import threading
import time
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple, Union

import rosgraph.names
import rospy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Twist

from cqtd.calibration import DEFAULT_CALIBRATION_DIR

#: s, the graph's /diagnostics period (1 Hz).
DIAGNOSTICS_PERIOD = 1.0

Report = Union[None, DiagnosticStatus, Sequence[DiagnosticStatus],
               Tuple[int, str, Dict[str, str]]]


# ------------------------------------------------------------------------------ diagnostics
def quiet_at_shutdown(callback: Callable[..., None]) -> Callable[..., None]:
    """``callback`` (a timer's or a subscriber's) that ends quietly when it publishes while
    rospy shuts down: rospy closes the topics (its client shutdown hooks, while
    ``is_shutdown_requested``) before the timers and subscriber threads stop, and the publish
    would print "publish() to a closed topic" into the log. Any other error, and any error
    before shutdown, is raised as before."""
    @functools.wraps(callback)
    def run(*args: Any) -> None:
        try:
            callback(*args)
        except rospy.ROSException:
            if not (rospy.is_shutdown() or rospy.core.is_shutdown_requested()):
                raise
    return run


def loop_timer(period: float, callback: Callable[[rospy.timer.TimerEvent], None],
               reset: bool = False) -> rospy.Timer:
    """``rospy.Timer(period, callback)`` for a node's loop, the callback ``quiet_at_shutdown``."""
    return rospy.Timer(rospy.Duration(period), quiet_at_shutdown(callback), reset=reset)


def quiet_action_server(server: Any) -> Any:
    """An actionlib ``SimpleActionServer`` (or ``ActionServer``) not yet started, its status
    timer's callback made ``quiet_at_shutdown``: actionlib publishes the goals' status from a
    ``rospy.Timer`` of its own, and a tick while rospy closed the topics printed "publish() to
    a closed topic" from team_planner at 2 of 31 chaos shutdowns. Returns ``server``."""
    srv = getattr(server, "action_server", server)
    if getattr(srv, "started", False):
        raise ValueError("quiet_action_server: the server is started already (its timer holds "
                         "the callback): call it before start()")
    srv.publish_status_async = quiet_at_shutdown(srv.publish_status_async)
    return server


class Diagnostics:
    """Publishes this node's status on /diagnostics every ``period`` s from ``report()``.

    ``tick(name)`` counts a received/published message (reported as a rate, Hz); ``count(name)``
    a drop or error (reported as a running total); both appear only in the status built from a
    ``(level, message, extra)`` report. ``reset=True`` restarts the timer when the ROS clock
    jumps back (a bag replayed again) instead of ending its thread.
    """

    def __init__(self, report: Callable[[], Report], period: Optional[float] = DIAGNOSTICS_PERIOD,
                 reset: bool = False, queue_size: int = 5) -> None:
        self._report = report
        self._lock = threading.Lock()
        self._ticks: Dict[str, int] = {}
        self._counts: Dict[str, int] = {}
        self._last = rospy.get_time()
        self._pub = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=queue_size)
        self._timer = None
        if period is not None:
            if not (period > 0.0 and math.isfinite(period)):
                raise ValueError("Diagnostics: period must be a positive number of seconds, "
                                 "got %r" % (period,))
            self._timer = loop_timer(period, self._on_timer, reset=reset)

    def tick(self, name: str) -> None:
        with self._lock:
            self._ticks[name] = self._ticks.get(name, 0) + 1

    def count(self, name: str) -> None:
        with self._lock:
            self._counts[name] = self._counts.get(name, 0) + 1

    def counts(self) -> Dict[str, int]:
        with self._lock:
            return dict(self._counts)

    def _on_timer(self, _event) -> None:
        self.publish()

    def publish(self) -> None:
        """Ask the node for its report and publish it now (the timer calls this)."""
        statuses = self._statuses(self._report())
        if not statuses:
            return
        arr = DiagnosticArray()
        arr.header.stamp = rospy.Time.now()
        arr.status = statuses
        self._pub.publish(arr)

    def _statuses(self, report: Report) -> List[DiagnosticStatus]:
        if report is None:
            return []
        if isinstance(report, DiagnosticStatus):
            return [report]
        if isinstance(report, tuple) and len(report) == 3 and isinstance(report[0], int):
            return [self._status(*report)]
        statuses = list(report)
        for s in statuses:
            if not isinstance(s, DiagnosticStatus):
                raise TypeError("Diagnostics: report() returned %r; expected a DiagnosticStatus, "
                                "a list of them, (level, message, extra) or None" % (s,))
        return statuses

    def _status(self, level: int, message: str, extra: Dict[str, str]) -> DiagnosticStatus:
        now = rospy.get_time()
        with self._lock:
            span = max(now - self._last, 1e-6)
            rates = {k: v / span for k, v in self._ticks.items()}
            self._ticks = {k: 0 for k in self._ticks}
            counts = dict(self._counts)
            self._last = now
        values: List[KeyValue] = [KeyValue("rate %s (Hz)" % k, "%.1f" % v)
                                  for k, v in sorted(rates.items())]
        values += [KeyValue("count %s" % k, str(v)) for k, v in sorted(counts.items())]
        values += [KeyValue(k, v) for k, v in extra.items()]
        return DiagnosticStatus(level=level, name=rospy.get_name(), message=message,
                                hardware_id=rospy.get_namespace().strip("/") or "/",
                                values=values)


def age_text(age: Optional[float]) -> str:
    """An age (s) for a diagnostic value: "never" when there is none."""
    return "never" if age is None or not math.isfinite(age) else "%.3f" % age


# -------------------------------------------------------------------------- zero on shutdown
Output = Union[rospy.Publisher, Tuple[rospy.Publisher, object]]


class ZeroOnShutdown:
    """Zero commands when the node stops (registered with ``rospy.on_shutdown``; also callable).

    ``outputs``: publishers (each gets a zero ``Twist``) or ``(publisher, message)`` pairs (a
    deadman's ``Bool(False)``). ``stop`` runs first (the node's loop stops publishing: set its
    flag under its lock), then ``repeats`` rounds of every output ``interval`` s apart, then
    ``then`` (a last message of its own), then ``flush`` s for the publisher threads to send.
    """

    def __init__(self, outputs: Iterable[Output], stop: Optional[Callable[[], None]] = None,
                 then: Optional[Callable[[], None]] = None, repeats: int = 3,
                 interval: float = 0.05, flush: float = 0.1) -> None:
        self.outputs: List[Tuple[rospy.Publisher, object]] = []
        for out in outputs:
            pub, msg = out if isinstance(out, tuple) else (out, None)
            if not isinstance(pub, rospy.Publisher):
                raise TypeError("ZeroOnShutdown: %r is not a rospy.Publisher" % (pub,))
            self.outputs.append((pub, Twist() if msg is None else msg))
        if repeats < 1 or interval < 0.0 or flush < 0.0:
            raise ValueError("ZeroOnShutdown: repeats >= 1, interval and flush >= 0 s "
                             "(got %r, %r, %r)" % (repeats, interval, flush))
        self.stop, self.then = stop, then
        self.repeats, self.interval, self.flush = int(repeats), float(interval), float(flush)
        self._done = False
        self._once = threading.Lock()
        rospy.on_shutdown(self)

    @property
    def done(self) -> bool:
        return self._done

    def __call__(self) -> None:
        with self._once:
            if self._done:
                return
            self._done = True
        if self.stop is not None:
            self.stop()
        for i in range(self.repeats):
            for pub, msg in self.outputs:
                pub.publish(msg)
            if i + 1 < self.repeats:
                time.sleep(self.interval)
        if self.then is not None:
            self.then()
        time.sleep(self.flush)   # let the publisher threads send before the sockets close


# ----------------------------------------------------------------------------------- names
def robot_namespace(name: str) -> str:
    """A robot's namespace for a team-level node, without a trailing '/': absolute names stay,
    relative names resolve beside the node's own namespace (``/team`` -> ``/go1_a``;
    ``/t1/team`` -> ``/t1/go1_a``), so a whole team graph can be pushed down one namespace."""
    if not name.strip("/"):
        raise ValueError("robot namespace: empty name %r" % (name,))
    if name.startswith("/"):
        return name.rstrip("/")
    return rosgraph.names.ns_join(parent_namespace(), name.strip("/"))


def parent_namespace() -> str:
    """The parent of the node's namespace ('/' for a node in /team), ending in '/'."""
    return rosgraph.names.namespace(rospy.get_namespace().rstrip("/") or "/")


def namespace_robot() -> str:
    """The robot a per-robot node serves by default: the last part of its namespace
    (``/go1_a/`` -> ``go1_a``; '' at the root)."""
    return rospy.get_namespace().strip("/").split("/")[-1]


def namespace_frame(name: str, configured: str = "") -> str:
    """``configured`` if set, else ``<ns>/<name>`` (the node's namespace without the leading
    '/': tf2 frame ids carry none)."""
    if configured:
        return configured
    ns = rospy.get_namespace().strip("/")
    return "%s/%s" % (ns, name) if ns else name


# ----------------------------------------------------------------------------- repository
def repo_root() -> str:
    """The repository's root: the folder holding the shipped calibration/ (the core's
    ``DEFAULT_CALIBRATION_DIR``), so every adapter agrees with the core on where it is."""
    return os.path.dirname(os.path.abspath(DEFAULT_CALIBRATION_DIR))


def revision(root: str = "") -> str:
    """``git describe --always --dirty`` of the repository ("unknown" outside a checkout)."""
    try:
        rev = subprocess.run(["git", "-C", root or repo_root(), "describe", "--always",
                              "--dirty"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                             timeout=5, universal_newlines=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        rev = ""
    return rev or "unknown"
