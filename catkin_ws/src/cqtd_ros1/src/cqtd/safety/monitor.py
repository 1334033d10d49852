"""The payload ball-joint safety monitor: one verdict (OK / SLOW / STOP) for the whole team.

Both robots carry one rigid payload, so a fault on one robot is a fault of the team: the
monitor looks at both robots' fused poses (map frame), their CHAMP health and their tracking
errors and grades every figure against a SLOW and a STOP threshold:

* mount-distance error ``|m_a - m_b| - D`` (m; 3-D with mount heights from an elevation map,
  planar without one, SPEC section 2),
* payload pitch (rad; only with a map),
* each robot's heading relative to side-by-side, folded mod pi (rad; optional ball-joint limit),
* each robot's tracking error (m; only while its tracker reports one),
* pose staleness and CHAMP health (STOP only): a missing, stale or non-finite input is STOP,
* the liveness of the command chain's nodes (STOP only, ``cqtd.safety.liveness``): a node that
  is missing, silent or restarted is STOP, and the reason names it.

Teleop is a mode: while a person drives (``teleop=True``) the checks that assume a plan (the
tracking errors) are suspended; the payload's limits, CHAMP health, pose staleness and node
liveness still STOP.

STOP **latches**: it holds until ``clear(now)`` is called while no STOP cause remains. Latching
starts once the team is *ready*: every input and every supervised node seen, and the verdict
free of STOP causes for ``ready_settle`` seconds (start-up's own gaps do not latch); until then
the team is STOP, unlatched (unless ``latch_before_ready``). SLOW
clears with hysteresis: every graded figure must stay below ``(1 - hysteresis)`` times its SLOW
threshold for ``clear_delay`` seconds. Time is an argument (``now``, s); nothing here reads a
clock.
"""

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar, Dict, List, Optional, Sequence, Tuple

import numpy as np
from pydantic import Field, model_validator

from cqtd.calibration import TeamGeometry
from cqtd.config import StrictModel
from cqtd.safety.liveness import LivenessConfig, NodeFault
from cqtd.team.constraints import relative_yaw
from cqtd.team.kinematics import team_pose
from cqtd.terrain.elevation_map import ElevationMap

Pose2 = Tuple[float, float, float]


class SafetyLevel(IntEnum):
    """The team's verdict (the values of cqtd_ros1/SafetyStatus's constants)."""

    OK = 0
    SLOW = 1
    STOP = 2


class SafetyConfig(StrictModel):
    """Thresholds of the payload monitor (a figure above SLOW slows the team, above STOP stops it)."""

    renamed_keys: ClassVar[Dict[str, str]] = {"pose_timeout": "pose_age_stop_s"}

    # Judged on the two fused poses, so the thresholds include both estimators' noise (a few cm
    # each with the default pose source); a rigid payload cannot stretch, so a larger apparent
    # error means a robot slipped or an estimate failed.
    mount_error_slow: float = Field(0.08, gt=0.0, le=0.5,
                                    description="m, | |m_a - m_b| - D | that slows the team")
    mount_error_stop: float = Field(0.15, gt=0.0, le=0.5,
                                    description="m, | |m_a - m_b| - D | that stops the team")
    pitch_slow_deg: float = Field(20.0, gt=0.0, lt=90.0, description="deg, |payload pitch|")
    pitch_stop_deg: float = Field(25.0, gt=0.0, lt=90.0, description="deg, |payload pitch|")
    relative_yaw_slow_deg: Optional[float] = Field(
        None, gt=0.0, le=90.0, description="deg, |heading - side-by-side| (mod 180); None = off")
    relative_yaw_stop_deg: Optional[float] = Field(
        None, gt=0.0, le=90.0, description="deg, |heading - side-by-side| (mod 180); None = off")
    pose_age_stop_s: float = Field(0.3, gt=0.0, le=10.0,
                                   description="s, a fused pose older than this is STOP (and a "
                                               "monitor update older than this cannot clear one)")
    champ_timeout: float = Field(0.3, gt=0.0, le=10.0, description="s, oldest usable champ_ok")
    tracking_error_slow: float = Field(0.15, gt=0.0, le=10.0, description="m")
    tracking_error_stop: float = Field(0.4, gt=0.0, le=10.0, description="m")
    hysteresis: float = Field(0.1, ge=0.0, lt=1.0,
                              description="fraction: SLOW clears below (1 - h) x its threshold")
    clear_delay: float = Field(0.5, ge=0.0, le=60.0,
                               description="s, figures stay below the clear level this long")
    latch_before_ready: bool = Field(
        False, description="latch STOP for missing inputs before every input has been seen once")
    ready_settle: float = Field(
        2.0, ge=0.0, le=60.0, description="s, the inputs must be all present and STOP-free this "
                                          "long after start-up before STOPs latch")

    @model_validator(mode="after")
    def _ordered(self) -> "SafetyConfig":
        pairs = [("mount_error", self.mount_error_slow, self.mount_error_stop),
                 ("pitch", self.pitch_slow_deg, self.pitch_stop_deg),
                 ("tracking_error", self.tracking_error_slow, self.tracking_error_stop),
                 ("relative_yaw", self.relative_yaw_slow_deg, self.relative_yaw_stop_deg)]
        for name, slow, stop in pairs:
            if slow is not None and stop is not None and slow > stop:
                raise ValueError("%s_slow (%g) must not exceed %s_stop (%g)"
                                 % (name, slow, name, stop))
        return self


class PayloadMonitorNodeConfig(StrictModel):
    """payload_monitor_node's private params (config/safety.yaml)."""

    robots: List[str] = Field(["go1_a", "go1_b"], min_length=2, max_length=2,
                              description="robot 1 and robot 2 namespaces")
    rate: float = Field(20.0, gt=0.0, le=200.0, description="Hz, /team/safety publish rate")
    calibration_dir: str = Field("", description="folder with team.yaml; '' = shipped calibration")
    map_file: str = Field("", description="SPEC 3 .npz for mount heights; '' = planar distance")
    tracking_timeout: float = Field(0.5, gt=0.0, le=10.0,
                                    description="s, an older tracker/error counts as absent")
    markers: bool = Field(True, description="publish the safety text marker on /team/markers")
    thresholds: SafetyConfig = SafetyConfig()
    liveness: LivenessConfig = LivenessConfig()


@dataclass(frozen=True)
class SafetyStatus:
    """The monitor's verdict at ``stamp`` (figures NaN where unknown).

    Attributes:
        stamp: s, the ``now`` of the update.
        level: the verdict both robots obey.
        latched: a STOP is latched (needs ``clear``).
        raw_level: what the current inputs alone give (no latch, no hysteresis).
        reasons: one line per active reason.
        mount_distance_error: m, |m_a - m_b| - D (signed).
        payload_pitch: rad.
        relative_yaw: rad, each robot's heading relative to side-by-side, folded mod pi.
        pose_age: s, age of each robot's fused pose.
        tracking_error: m, each robot's distance from its plan reference.
        teleop: a person drives (tracking checks suspended).
        ready: every input and node seen and settled: STOPs latch from now on.
    """

    stamp: float
    level: SafetyLevel
    latched: bool
    raw_level: SafetyLevel
    reasons: Tuple[str, ...]
    mount_distance_error: float
    payload_pitch: float
    relative_yaw: Tuple[float, float]
    pose_age: Tuple[float, float]
    tracking_error: Tuple[float, float]
    teleop: bool = False
    ready: bool = False


class _Grades:
    """Collects per-figure levels, reasons and the figures SLOW hysteresis looks at."""

    def __init__(self) -> None:
        self.level = SafetyLevel.OK
        self.reasons: List[str] = []
        self.stop_reasons: List[str] = []
        self.slow_exceeded = False
        self.below_clear = True

    def stop(self, reason: str) -> None:
        self.level = SafetyLevel.STOP
        self.reasons.append("STOP: " + reason)
        self.stop_reasons.append(reason)

    def grade(self, what: str, value: float, slow: Optional[float], stop: Optional[float],
              hysteresis: float, unit: str = "") -> None:
        """Grade ``|value|`` against the thresholds (same units; None = not checked)."""
        v = abs(value)
        if stop is not None and v > stop:
            self.stop("%s %.3g%s > %.3g%s" % (what, v, unit, stop, unit))
        elif slow is not None and v > slow:
            self.level = max(self.level, SafetyLevel.SLOW)
            self.reasons.append("SLOW: %s %.3g%s > %.3g%s" % (what, v, unit, slow, unit))
        if slow is not None:
            if v > slow:
                self.slow_exceeded = True
            if v > slow * (1.0 - hysteresis):
                self.below_clear = False


class PayloadMonitor:
    """Grades the team's inputs; keeps the STOP latch and the SLOW hysteresis.

    Args:
        config: thresholds.
        geom: the team geometry (mount distance D, mount heights, robot names).
        emap: optional elevation map for the mounts' heights (3-D distance and pitch); without
            it the mount distance is planar and pitch is not monitored.
    """

    def __init__(self, config: SafetyConfig, geom: TeamGeometry,
                 emap: Optional[ElevationMap] = None,
                 robot_names: Optional[Sequence[str]] = None) -> None:
        self.config = config
        self.geom = geom
        self.emap = emap
        self.names = tuple(robot_names) if robot_names is not None else geom.robot_names
        self._latched = False
        self._latch_reasons: List[str] = []
        self._latched_at = 0.0
        self._slow_active = False
        self._clear_since: Optional[float] = None
        self._ready = False
        self._settled_since: Optional[float] = None
        self._last: Optional[SafetyStatus] = None

    @property
    def last(self) -> Optional[SafetyStatus]:
        """The last status ``update`` returned (None before the first)."""
        return self._last

    # ----------------------------------------------------------------- figures
    def _mount_figures(self, a: Pose2, b: Pose2) -> Tuple[float, float]:
        """(|m_a - m_b| - D, pitch) for two poses; pitch NaN without heights."""
        planar = math.hypot(b[0] - a[0], b[1] - a[1])
        if self.emap is not None:
            tp = team_pose(self.emap, self.geom, np.array([[a[:2], b[:2]]]),
                           np.array([[a[2], b[2]]]))
            dist, pitch = float(tp.mount_distance[0]), float(tp.payload[0, 4])
            if math.isfinite(dist) and math.isfinite(pitch):
                return dist - self.geom.mount_distance, pitch
        return planar - self.geom.mount_distance, float("nan")

    # ------------------------------------------------------------------ update
    def update(self, now: float, poses: Sequence[Optional[Pose2]],
               pose_stamps: Sequence[Optional[float]], champ_ok: Sequence[Optional[bool]],
               champ_stamps: Sequence[Optional[float]],
               tracking_errors: Sequence[Optional[float]] = (None, None),
               node_faults: Sequence[NodeFault] = (), restarts: Sequence[str] = (),
               teleop: bool = False) -> SafetyStatus:
        """The verdict at ``now`` (s).

        Args:
            poses: each robot's fused (x, y, yaw) (m, m, rad, map frame), None if never seen.
            pose_stamps: each pose's stamp (s), None if never seen.
            champ_ok: each robot's CHAMP health, None if never seen.
            champ_stamps: when each champ_ok arrived (s).
            tracking_errors: each robot's tracking error (m), None = no tracker running.
            node_faults: the supervised nodes missing or silent now (each a STOP naming it).
            restarts: nodes that restarted since the last update (each a STOP, latched).
            teleop: a person drives: the tracking errors are not graded.
        """
        cfg = self.config
        g = _Grades()
        ages = []
        usable: List[Optional[Pose2]] = []
        seen_all = True
        for i, name in enumerate(self.names):
            pose, stamp = poses[i], pose_stamps[i]
            if pose is None or stamp is None:
                g.stop("no pose from %s" % name)
                ages.append(float("nan"))
                usable.append(None)
                seen_all = False
                continue
            if not all(math.isfinite(v) for v in pose) or not math.isfinite(stamp):
                g.stop("pose of %s is not finite" % name)
                ages.append(float("nan"))
                usable.append(None)
                continue
            age = now - stamp
            ages.append(age)
            usable.append(tuple(pose))  # type: ignore[arg-type]
            if age > cfg.pose_age_stop_s:
                g.stop("pose of %s is stale (%.2f s > %.2f s)" % (name, age, cfg.pose_age_stop_s))
            elif age < -cfg.pose_age_stop_s:
                g.stop("pose of %s is stamped %.2f s in the future" % (name, -age))
        for i, name in enumerate(self.names):
            ok, stamp = champ_ok[i], champ_stamps[i]
            if ok is None or stamp is None:
                g.stop("no champ_ok from %s" % name)
                seen_all = False
            elif now - stamp > cfg.champ_timeout:
                g.stop("champ_ok of %s is stale (%.2f s > %.2f s)"
                       % (name, now - stamp, cfg.champ_timeout))
            elif not ok:
                g.stop("CHAMP on %s is not ok" % name)

        mount_err = pitch = float("nan")
        rel = (float("nan"), float("nan"))
        a, b = usable
        if a is not None and b is not None:
            mount_err, pitch = self._mount_figures(a, b)
            g.grade("mount-distance error", mount_err, cfg.mount_error_slow,
                    cfg.mount_error_stop, cfg.hysteresis, " m")
            if math.isfinite(pitch):
                g.grade("payload pitch", math.degrees(pitch), cfg.pitch_slow_deg,
                        cfg.pitch_stop_deg, cfg.hysteresis, " deg")
            psi = math.atan2(b[1] - a[1], b[0] - a[0])
            r = relative_yaw(np.array([[a[2], b[2]]]), np.array([psi]))[0]
            rel = (float(r[0]), float(r[1]))
            if cfg.relative_yaw_slow_deg is not None or cfg.relative_yaw_stop_deg is not None:
                for name, ry in zip(self.names, rel):
                    g.grade("relative yaw of %s" % name, math.degrees(ry),
                            cfg.relative_yaw_slow_deg, cfg.relative_yaw_stop_deg,
                            cfg.hysteresis, " deg")

        for fault in node_faults:
            g.stop(fault.describe())
            seen_all = seen_all and fault.kind != "missing"
        for node in restarts:
            g.stop("node %s restarted (it starts at zero)" % node)

        track = []
        for name, err in zip(self.names, tracking_errors):
            if err is None or teleop:
                track.append(float("nan"))
            elif not math.isfinite(err):
                g.stop("tracking error of %s is not finite" % name)
                track.append(float("nan"))
            else:
                track.append(float(err))
                g.grade("tracking error of %s" % name, err, cfg.tracking_error_slow,
                        cfg.tracking_error_stop, cfg.hysteresis, " m")

        # STOP latch: once every input has been seen and stayed STOP-free for ready_settle s
        # (or always, if configured so).
        if not self._ready:
            if seen_all and g.level != SafetyLevel.STOP:
                if self._settled_since is None:
                    self._settled_since = now
                self._ready = now - self._settled_since >= cfg.ready_settle
            else:
                self._settled_since = None
        if g.level == SafetyLevel.STOP and not self._latched and (
                self._ready or cfg.latch_before_ready):
            self._latched = True
            self._latch_reasons = list(g.stop_reasons)
            self._latched_at = now
        # SLOW hysteresis.
        if g.slow_exceeded:
            self._slow_active = True
            self._clear_since = None
        elif self._slow_active:
            if g.below_clear:
                if self._clear_since is None:
                    self._clear_since = now
                if now - self._clear_since >= cfg.clear_delay:
                    self._slow_active = False
                    self._clear_since = None
            else:
                self._clear_since = None

        reasons = list(g.reasons)
        if self._latched:
            reasons.append("STOP latched at %.2f s (%s): call clear_stop once the cause is gone"
                           % (self._latched_at, "; ".join(self._latch_reasons)))
        if g.level == SafetyLevel.STOP or self._latched:
            level = SafetyLevel.STOP
        elif not self._ready and not cfg.latch_before_ready:
            level = SafetyLevel.STOP
            reasons.append("STOP: starting: every input present, settling for %.1f s"
                           % cfg.ready_settle)
        elif self._slow_active:
            level = SafetyLevel.SLOW
            if g.level < SafetyLevel.SLOW:
                reasons.append("SLOW: held by hysteresis")
        else:
            level = SafetyLevel.OK
        self._last = SafetyStatus(
            stamp=now, level=level, latched=self._latched, raw_level=g.level,
            reasons=tuple(reasons), mount_distance_error=mount_err, payload_pitch=pitch,
            relative_yaw=rel, pose_age=(ages[0], ages[1]), tracking_error=(track[0], track[1]),
            teleop=bool(teleop), ready=self._ready)
        return self._last

    def latch(self, now: float, reason: str) -> None:
        """Latch a STOP from outside the inputs (e.g. the monitor itself was restarted while the
        team ran); ``clear`` releases it like any other. The team counts as ready from now."""
        self._ready = True
        self._latched = True
        self._latch_reasons = [reason]
        self._latched_at = now

    def operator_stop(self, now: float, reason: str = "operator STOP") -> None:
        """An operator's e-stop: a latched STOP with ``reason`` (added to the reasons of one
        already latched), released by ``clear`` like any other."""
        if self._latched:
            if reason not in self._latch_reasons:
                self._latch_reasons = list(self._latch_reasons) + [reason]
            return
        self.latch(now, reason)

    def clear(self, now: float) -> Tuple[bool, str]:
        """Release a latched STOP if its cause is gone; (success, message) for the operator.

        The cause is judged by the last ``update``, which must be no older than the pose
        timeout (s) at ``now``.
        """
        if not self._latched:
            return True, "no STOP latched"
        last = self._last
        if last is None or now - last.stamp > self.config.pose_age_stop_s:
            return False, "cannot clear: the monitor has not evaluated its inputs recently"
        if last.raw_level == SafetyLevel.STOP:
            causes = [r for r in last.reasons if r.startswith("STOP: ")]
            return False, "cannot clear, the cause persists: " + "; ".join(
                r[len("STOP: "):] for r in causes)
        self._latched = False
        self._latch_reasons = []
        return True, "STOP cleared (latched at %.2f s)" % self._latched_at
