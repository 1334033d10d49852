"""Heartbeats of the command chain's nodes (the sending side of ``cqtd.safety.liveness``).

A supervised node creates one ``Heartbeat`` and calls ``beat()`` from its own control loop (the
timer or loop that produces its output), never from a helper thread: a node whose loop hangs
then goes silent like a dead one. ``beat`` publishes ``cqtd_ros1/Heartbeat`` on the node's
private ``~heartbeat`` topic (``/go1_a/tracker/heartbeat``) at most ``rate`` times a second, so a
30-50 Hz loop costs a 20 Hz topic. The payload monitor subscribes to each supervised node's
topic: when a node's process dies, the operating system closes that connection at once and the
monitor sees the loss within milliseconds; a hung node is caught by the beats' age.
"""

import os
import socket
import time

import rospy

from cqtd_ros1.msg import Heartbeat as HeartbeatMsg

#: Hz, the most beats a node sends (the monitor's liveness timeout is a few periods of this).
HEARTBEAT_RATE = 20.0


def instance_id() -> str:
    """This process's identity: host, pid and wall-clock start (a respawn changes it)."""
    return "%s:%d:%.3f" % (socket.gethostname(), os.getpid(), time.time())


class Heartbeat:
    """Publishes this node's beat, throttled to ``rate`` Hz (by the node's ROS clock)."""

    def __init__(self, rate: float = HEARTBEAT_RATE) -> None:
        self.period = 1.0 / float(rate)
        self.node = rospy.get_name()
        self.instance = instance_id()
        self._last = None
        self._pub = rospy.Publisher("~heartbeat", HeartbeatMsg, queue_size=5)

    def beat(self) -> None:
        """Send a beat unless one went out less than a period ago."""
        now = rospy.get_time()
        if self._last is not None and 0.0 <= now - self._last < 0.9 * self.period:
            return
        self._last = now
        msg = HeartbeatMsg(node=self.node, instance=self.instance)
        msg.header.stamp = rospy.Time.from_sec(now)
        self._pub.publish(msg)
