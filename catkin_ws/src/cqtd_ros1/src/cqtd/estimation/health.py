"""What pose_ekf_node's diagnostics say: one level and the reasons, judged from the filter's
counters over the last period.

Rules (``judge``), each reason naming the sensor and, where it applies, the axis or frame:

- ERROR: the filter has not started (waiting for odometry with a pose, or for the first
  absolute pose when ``initial_pose.source`` is ``absolute``); odometry messages were dropped
  in the period because their frame has no transform to base (odometry carries the estimate);
- WARN: odometry, or an IMU that fuses an axis, never applied or not applied for longer than its
  timeout (stale now, or at some moment of the period: a gap shorter than the period between two
  diagnostics is reported too); an absolute pose applied once and not for longer than
  ``absolute_pose_timeout`` (lost; a source that never spoke is fine, it is optional); IMU or
  pose messages dropped for a missing transform; a fused axis gated in at least
  ``gated_warn_fraction`` of its messages (at least ``MIN_GATED`` of them) over the period;
- WARN: the absolute pose re-anchored in the period (``pose.reanchor_after``: its source jumped);
- the adapter's events of the period, at their own level (the clock jumping back: WARN);
- OK otherwise: fusing odometry and IMU, with or without an absolute pose, is the design.
"""

import copy
from dataclasses import dataclass
from enum import IntEnum
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from cqtd.estimation.config import PoseEkfNodeConfig
from cqtd.estimation.ekf import Sensor, SensorStats

#: Fewest gated messages of an axis in a period for a "gated" warning.
MIN_GATED = 3


class Level(IntEnum):
    """diagnostic_msgs/DiagnosticStatus levels."""

    OK = 0
    WARN = 1
    ERROR = 2


@dataclass(frozen=True)
class Health:
    level: Level
    message: str
    reasons: Tuple[Tuple[Level, str], ...]


def snapshot(stats: Mapping[Sensor, SensorStats]) -> Dict[Sensor, SensorStats]:
    """A copy of the counters, to compare the next period against."""
    return {s: copy.deepcopy(st) for s, st in stats.items()}


def judge(cfg: PoseEkfNodeConfig, initialised: bool, has_absolute: bool,
          stats: Mapping[Sensor, SensorStats], before: Mapping[Sensor, SensorStats],
          staleness: Mapping[Sensor, Optional[float]],
          fused: Mapping[Sensor, Tuple[str, ...]],
          missing_frames: Mapping[Sensor, str],
          worst_staleness: Optional[Mapping[Sensor, Optional[float]]] = None,
          events: Sequence[Tuple[Level, str]] = ()) -> Health:
    """The health over the period since ``before`` (see the module docstring).

    Args:
        stats, before: the filter's counters now and at the start of the period.
        staleness: per sensor, s since its last applied measurement (None: never).
        fused: per sensor, the axes it fuses (() = not used).
        missing_frames: per sensor, the last frame that had no transform to base (if any).
        worst_staleness: per sensor, the largest staleness seen during the period (s; the
            adapter samples it at its output rate); None: only ``staleness`` counts.
        events: what the adapter saw happen in the period (e.g. the clock jumping back), each
            with its level.
    """
    reasons: List[Tuple[Level, str]] = list(events)
    if not initialised:
        if cfg.filter.initial_pose.source == "absolute":
            reasons.append((Level.ERROR, "waiting for the first absolute pose "
                                         "(initial_pose.source absolute)"))
        else:
            reasons.append((Level.ERROR, "waiting for the first odometry message"))
    for sensor, timeout in ((Sensor.ODOM, cfg.odom_timeout), (Sensor.IMU, cfg.imu_timeout)):
        if sensor is Sensor.IMU and not fused[sensor]:
            continue
        age = staleness[sensor]
        worst = (worst_staleness or {}).get(sensor)
        if age is None:
            reasons.append((Level.WARN, "%s: none applied yet" % sensor.value))
        elif age > timeout:
            reasons.append((Level.WARN, "%s stale: none applied for %.1f s" % (sensor.value, age)))
        elif worst is not None and worst > timeout:
            reasons.append((Level.WARN, "%s was stale: a gap of %.1f s since the last report"
                            % (sensor.value, worst)))
    age = staleness[Sensor.POSE]
    if fused[Sensor.POSE] and age is not None and age > cfg.absolute_pose_timeout:
        reasons.append((Level.WARN, "absolute pose lost: none applied for %.1f s" % age))
    if stats[Sensor.POSE].reanchored > before[Sensor.POSE].reanchored:
        reasons.append((Level.WARN, "absolute pose re-anchored: the source jumped %.2f m"
                        % stats[Sensor.POSE].last_reanchor_jump))
    for sensor in Sensor:
        dropped = stats[sensor].no_transform - before[sensor].no_transform
        if dropped > 0:
            level = Level.ERROR if sensor is Sensor.ODOM else Level.WARN
            reasons.append((level, "%s: %d not fused, no transform from frame %r to base"
                            % (sensor.value, dropped, missing_frames.get(sensor, "?"))))
        for axis in fused[sensor]:
            gated = stats[sensor].axis_gated.get(axis, 0) - before[sensor].axis_gated.get(axis, 0)
            done = stats[sensor].axis_fused.get(axis, 0) - before[sensor].axis_fused.get(axis, 0)
            if gated >= MIN_GATED and gated >= cfg.gated_warn_fraction * (gated + done):
                reasons.append((Level.WARN, "%s %s gated out: %d of %d" % (
                    sensor.value, axis, gated, gated + done)))
    level = max((lv for lv, _ in reasons), default=Level.OK)
    if reasons:
        message = "; ".join(text for lv, text in sorted(reasons, key=lambda r: -r[0]))
    else:
        used = [s.value for s in (Sensor.ODOM, Sensor.IMU) if fused[s] or s is Sensor.ODOM]
        pose_age = staleness[Sensor.POSE]
        if pose_age is not None and pose_age <= cfg.absolute_pose_timeout:
            used.append("absolute pose")
        message = "fusing " + " + ".join(used)
        if not has_absolute:
            message += " (no absolute pose: dead reckoning from the start pose)"
    return Health(level, message, tuple(reasons))
