"""The pose EKF node's measurement queue: what the inputs' threads parsed, waiting for the
publish cycle, which applies it in stamp order (pose_ekf_node).

The queue belongs to one clock. When the clock jumps back (a bag replayed again, a restarted
simulation) the node restarts its filter and the queue (``restart``): every measurement of the
earlier clock is stale from then on, whether still queued, queued afterwards by a thread that
parsed it before the jump, or already taken by a publish cycle that applies it after the
restart. Each measurement carries the clock's epoch from when it was parsed (``epoch`` then),
and only those of the current epoch are applied (``current``). Without that, one measurement
stamped at the end of the earlier clock, reaching the restarted filter after the new clock's
first ones, moved the filter to its stamp, and the new clock's measurements were dropped as
late until the new clock caught up (the bag replay's ``clock_jump`` case, in 2 of 3 fresh-clone
test runs: 799 IMU messages late, the estimate 6.6 m behind).
"""

import threading
from typing import Any, List, Tuple

Item = Tuple[float, Any, Any, int]   # (stamp, sensor, payload, epoch)


class MeasurementQueue:
    """Measurements of one clock epoch, at most ``max_len`` (the oldest dropped beyond)."""

    def __init__(self, max_len: int) -> None:
        if max_len < 1:
            raise ValueError("MeasurementQueue: max_len must be >= 1, got %r" % (max_len,))
        self.max_len = int(max_len)
        self._lock = threading.Lock()
        self._items: List[Item] = []
        self._epoch = 0

    @property
    def epoch(self) -> int:
        """The current clock's number (0, then one more at each ``restart``)."""
        return self._epoch

    def current(self, epoch: int) -> bool:
        """Whether a measurement parsed in ``epoch`` belongs to the current clock."""
        return epoch == self._epoch

    def push(self, stamp: float, sensor: Any, payload: Any, epoch: int) -> List[Item]:
        """Queue a measurement parsed in ``epoch``; returns those dropped: it, when its epoch is
        past, else the oldest beyond ``max_len``."""
        item = (float(stamp), sensor, payload, int(epoch))
        with self._lock:
            if epoch != self._epoch:
                return [item]
            self._items.append(item)
            if len(self._items) <= self.max_len:
                return []
            dropped = self._items[:-self.max_len]
            del self._items[:-self.max_len]
            return dropped

    def take(self) -> List[Item]:
        """Everything queued, in stamp order (the queue is then empty)."""
        with self._lock:
            items, self._items = self._items, []
        return sorted(items, key=lambda item: item[0])

    def restart(self) -> int:
        """A new clock: the queue emptied, its measurements and all earlier ones stale; returns
        the number emptied."""
        with self._lock:
            n = len(self._items)
            self._items = []
            self._epoch += 1
        return n
