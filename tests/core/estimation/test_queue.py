"""cqtd.estimation.queue: the EKF node's measurement queue keeps one clock's measurements, in
stamp order; a clock that jumped back makes every earlier one stale, queued, queued late, or
already taken."""

import pytest

from cqtd.estimation.queue import MeasurementQueue


def test_measurements_come_out_in_stamp_order_and_the_queue_empties():
    q = MeasurementQueue(10)
    for stamp, name in ((2.0, "b"), (1.0, "a"), (3.0, "c")):
        assert q.push(stamp, "odom", name, q.epoch) == []
    assert [item[2] for item in q.take()] == ["a", "b", "c"]
    assert q.take() == []


def test_beyond_its_length_the_oldest_are_dropped_and_returned():
    q = MeasurementQueue(2)
    q.push(1.0, "imu", "a", 0)
    q.push(2.0, "imu", "b", 0)
    assert [d[2] for d in q.push(3.0, "imu", "c", 0)] == ["a"]
    assert [item[2] for item in q.take()] == ["b", "c"]
    with pytest.raises(ValueError):
        MeasurementQueue(0)


def test_after_a_restart_the_earlier_clocks_measurements_are_never_current():
    q = MeasurementQueue(10)
    epoch = q.epoch                                # a thread parsed a message at the old clock
    q.push(116.9, "odom", "queued before", epoch)
    taken = q.take()                               # a publish cycle took the batch ...
    q.push(116.95, "imu", "still queued", epoch)
    assert q.restart() == 1 and q.epoch == epoch + 1   # ... and then the clock jumped back
    # the batch taken before the restart is stale when applied after it
    assert [item[2] for item in taken] == ["queued before"]
    assert not q.current(taken[0][3])
    # a message parsed before the jump and queued after it is refused, returned as dropped
    assert [d[2] for d in q.push(116.97, "imu", "queued late", epoch)] == ["queued late"]
    # the new clock's own measurements go through
    assert q.push(100.1, "odom", "new", q.epoch) == []
    out = q.take()
    assert [item[2] for item in out] == ["new"] and q.current(out[0][3])
