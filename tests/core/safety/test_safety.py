"""The payload monitor (cqtd.safety.monitor): levels, hysteresis, latching and clearing, stale inputs."""

import math

import numpy as np
import pytest
import yaml
from pydantic import ValidationError

from cqtd.safety.monitor import (PayloadMonitor, PayloadMonitorNodeConfig, SafetyConfig,
                                 SafetyLevel)
from team_maps import build_map
from repo_paths import ROOT

#: The level tests were written for mount-distance thresholds of 0.03 / 0.05 m (the shipped
#: defaults are looser, since they judge fused poses); the logic under test is the same. They
#: start from a settled team (ready_settle 0); the start-up settling has tests of its own.
TIGHT_MOUNT = dict(mount_error_slow=0.03, mount_error_stop=0.05, ready_settle=0.0)
TIGHT = SafetyConfig(**TIGHT_MOUNT)

D = 1.20


def side_by_side(gap=D, psi=0.0, cx=2.0, cy=2.0, yaw_offsets=(0.0, 0.0)):
    """Robot poses with planar mount distance ``gap``, payload yaw ``psi``, facing psi + pi/2."""
    u = np.array([math.cos(psi), math.sin(psi)]) * 0.5 * gap
    h = psi + 0.5 * math.pi
    return [(cx - u[0], cy - u[1], h + yaw_offsets[0]), (cx + u[0], cy + u[1], h + yaw_offsets[1])]


class Feed:
    """Calls ``update`` with fresh inputs unless told otherwise."""

    def __init__(self, monitor):
        self.m = monitor

    def __call__(self, now, poses, pose_stamps=None, champ=(True, True), champ_stamps=None,
                 tracking=(None, None)):
        pose_stamps = (now, now) if pose_stamps is None else pose_stamps
        champ_stamps = (now, now) if champ_stamps is None else champ_stamps
        return self.m.update(now, poses, pose_stamps, champ, champ_stamps, tracking)


@pytest.fixture
def feed(geom):
    return Feed(PayloadMonitor(TIGHT, geom))


def test_nominal_team_is_ok(feed):
    s = feed(0.0, side_by_side())
    assert s.level == SafetyLevel.OK and not s.latched
    assert s.reasons == ()
    assert s.mount_distance_error == pytest.approx(0.0, abs=1e-9)
    assert math.isnan(s.payload_pitch)          # no map: pitch is not known
    assert s.relative_yaw == pytest.approx((0.0, 0.0), abs=1e-9)
    assert s.pose_age == (0.0, 0.0)


def test_mount_error_levels(feed):
    assert feed(0.0, side_by_side(D + 0.04)).level == SafetyLevel.SLOW
    s = feed(0.1, side_by_side(D - 0.06))
    assert s.level == SafetyLevel.STOP and s.latched
    assert s.mount_distance_error == pytest.approx(-0.06)
    assert any("mount-distance" in r for r in s.reasons)


def test_slow_clears_with_hysteresis_and_delay(feed):
    cfg = TIGHT
    assert feed(0.0, side_by_side(D + 0.035)).level == SafetyLevel.SLOW
    # just below the SLOW threshold but above (1 - hysteresis) x threshold: stays SLOW
    just_below = D + cfg.mount_error_slow * (1.0 - 0.5 * cfg.hysteresis)
    for t in np.arange(0.05, 2.0, 0.05):
        assert feed(t, side_by_side(just_below)).level == SafetyLevel.SLOW
    # well below: clears only after clear_delay
    t0 = 2.0
    assert feed(t0, side_by_side(D + 0.01)).level == SafetyLevel.SLOW
    assert feed(t0 + 0.5 * cfg.clear_delay, side_by_side(D + 0.01)).level == SafetyLevel.SLOW
    assert feed(t0 + cfg.clear_delay + 0.01, side_by_side(D + 0.01)).level == SafetyLevel.OK


def test_stop_latches_until_cleared_after_cause_is_gone(feed):
    m = feed.m
    feed(0.0, side_by_side())
    assert feed(0.05, side_by_side(D + 0.1)).level == SafetyLevel.STOP
    # cause persists: clear refused
    ok, msg = m.clear(0.06)
    assert not ok and "mount-distance" in msg
    # cause gone: still latched until cleared
    s = feed(0.1, side_by_side())
    assert s.level == SafetyLevel.STOP and s.latched and s.raw_level == SafetyLevel.OK
    assert any("latched" in r for r in s.reasons)
    assert feed(5.0, side_by_side()).level == SafetyLevel.STOP
    ok, msg = m.clear(5.01)
    assert ok, msg
    s = feed(5.05, side_by_side())
    assert s.level == SafetyLevel.OK and not s.latched


def test_clear_refused_when_evaluation_is_old(feed):
    feed(0.0, side_by_side())
    feed(0.05, side_by_side(D + 0.1))
    feed(0.1, side_by_side())
    ok, _ = feed.m.clear(10.0)
    assert not ok


def test_stale_pose_stops_and_latches(feed):
    feed(0.0, side_by_side())
    s = feed(1.0, side_by_side(), pose_stamps=(1.0, 0.5))
    assert s.level == SafetyLevel.STOP and s.latched
    assert s.pose_age == pytest.approx((0.0, 0.5))
    assert any("stale" in r for r in s.reasons)
    s = feed(1.1, side_by_side())
    assert s.level == SafetyLevel.STOP  # latched


def test_missing_inputs_stop_but_do_not_latch_before_ready(feed):
    s = feed.m.update(0.0, [None, None], [None, None], [None, None], [None, None])
    assert s.level == SafetyLevel.STOP and not s.latched
    assert feed(0.1, side_by_side()).level == SafetyLevel.OK
    # once ready, a missing input latches
    s = feed(0.2, [side_by_side()[0], None], pose_stamps=(0.2, None))
    assert s.level == SafetyLevel.STOP and s.latched


def test_latch_before_ready_option(geom):
    feed = Feed(PayloadMonitor(SafetyConfig(latch_before_ready=True, **TIGHT_MOUNT), geom))
    feed.m.update(0.0, [None, None], [None, None], [None, None], [None, None])
    assert feed(0.1, side_by_side()).level == SafetyLevel.STOP


@pytest.mark.parametrize("champ,stamps", [((True, False), None), ((True, None), (0.0, None)),
                                          ((True, True), (1.0, 0.5))])
def test_champ_not_ok_or_stale_stops(feed, champ, stamps):
    s = feed(1.0, side_by_side(), champ=champ, champ_stamps=stamps)
    assert s.level == SafetyLevel.STOP
    assert any("champ" in r.lower() for r in s.reasons)


def test_non_finite_pose_stops(feed):
    p = side_by_side()
    p[1] = (float("nan"), 0.0, 0.0)
    assert feed(0.0, p).level == SafetyLevel.STOP


def test_tracking_error_levels(feed):
    assert feed(0.0, side_by_side(), tracking=(0.05, None)).level == SafetyLevel.OK
    s = feed(0.1, side_by_side(), tracking=(0.05, 0.2))
    assert s.level == SafetyLevel.SLOW and s.tracking_error[1] == pytest.approx(0.2)
    assert feed(0.2, side_by_side(), tracking=(0.5, 0.0)).level == SafetyLevel.STOP


def test_relative_yaw_limit_only_when_configured(geom):
    poses = side_by_side(yaw_offsets=(0.0, math.radians(40)))
    free = Feed(PayloadMonitor(TIGHT, geom))
    assert free(0.0, poses).level == SafetyLevel.OK
    limited = Feed(PayloadMonitor(SafetyConfig(ready_settle=0.0, relative_yaw_slow_deg=30.0,
                                               relative_yaw_stop_deg=45.0), geom))
    s = limited(0.0, poses)
    assert s.level == SafetyLevel.SLOW
    assert s.relative_yaw[1] == pytest.approx(math.radians(40))
    # facing the other way is still side-by-side (folded mod pi)
    assert limited(0.1, side_by_side(yaw_offsets=(math.pi, 0.0))).level == SafetyLevel.SLOW
    assert limited(0.2, side_by_side(yaw_offsets=(0.0, math.radians(50)))).level \
        == SafetyLevel.STOP


def test_heights_from_map_give_3d_distance_and_pitch(geom):
    slope = 0.3   # rise per metre along x
    emap = build_map((6.0, 6.0), 0.05, terrain=lambda x, y: slope * x)
    # planar gap chosen so the 3-D mount distance is exactly D on the slope
    gap = D / math.sqrt(1.0 + slope ** 2)
    poses = side_by_side(gap, cx=3.0, cy=3.0)
    with_map = Feed(PayloadMonitor(TIGHT, geom, emap))
    s = with_map(0.0, poses)
    assert s.mount_distance_error == pytest.approx(0.0, abs=2e-3)
    assert s.payload_pitch == pytest.approx(math.atan(slope), abs=2e-3)
    assert s.level == SafetyLevel.OK
    planar = Feed(PayloadMonitor(TIGHT, geom))
    assert planar(0.0, poses).level == SafetyLevel.STOP   # planar gap is ~6 cm short
    steep = build_map((6.0, 6.0), 0.05, terrain=lambda x, y: 0.5 * x)
    s = Feed(PayloadMonitor(SafetyConfig(mount_error_stop=0.5, mount_error_slow=0.5, ready_settle=0.0), geom,
                            steep))(0.0, side_by_side(D / math.sqrt(1.25), cx=3.0, cy=3.0))
    assert s.level == SafetyLevel.STOP and any("pitch" in r for r in s.reasons)


def test_config_rejects_unordered_thresholds_and_unknown_keys():
    with pytest.raises(ValidationError):
        SafetyConfig(mount_error_slow=0.06, mount_error_stop=0.05)
    with pytest.raises(ValidationError):
        SafetyConfig.model_validate({"pose_timeot": 0.3})
    assert SafetyConfig(pose_age_stop_s=1).pose_age_stop_s == 1.0


def test_shipped_yaml_parses_to_the_documented_defaults():
    path = (ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "config"
            / "safety.yaml")
    assert PayloadMonitorNodeConfig.model_validate(yaml.safe_load(path.read_text())) \
        == PayloadMonitorNodeConfig()


def test_node_faults_stop_and_name_the_node_and_a_restart_latches(geom):
    from cqtd.safety.liveness import Liveness

    live = Liveness(["/go1_a/tracker"], 0.2)
    m = PayloadMonitor(TIGHT, geom)
    poses = side_by_side()
    live.beat("/go1_a/tracker", "i1", 0.0)
    s = m.update(0.1, poses, (0.1, 0.1), (True, True), (0.1, 0.1), (None, None),
                 live.faults(0.1), live.take_restarts())
    assert s.level == SafetyLevel.OK
    s = m.update(0.5, poses, (0.5, 0.5), (True, True), (0.5, 0.5), (None, None),
                 live.faults(0.5), live.take_restarts())
    assert s.level == SafetyLevel.STOP and s.latched
    assert any("/go1_a/tracker" in r and "silent" in r for r in s.reasons), s.reasons
    # The node comes back as a new process: one more STOP reason, still latched; once it beats,
    # clear_stop releases the team.
    live.beat("/go1_a/tracker", "i2", 0.6)
    s = m.update(0.6, poses, (0.6, 0.6), (True, True), (0.6, 0.6), (None, None),
                 live.faults(0.6), live.take_restarts())
    assert any("restarted" in r for r in s.reasons) and s.latched
    live.beat("/go1_a/tracker", "i2", 0.7)
    m.update(0.7, poses, (0.7, 0.7), (True, True), (0.7, 0.7), (None, None),
             live.faults(0.7), live.take_restarts())
    ok, msg = m.clear(0.7)
    assert ok, msg


def test_a_missing_node_holds_start_up_unlatched(geom):
    from cqtd.safety.liveness import Liveness

    live = Liveness(["/team/team_planner"], 0.2)
    m = PayloadMonitor(TIGHT, geom)
    s = m.update(0.0, side_by_side(), (0.0, 0.0), (True, True), (0.0, 0.0), (None, None),
                 live.faults(0.0))
    assert s.level == SafetyLevel.STOP and not s.latched and not s.ready
    assert any("team_planner" in r and "not running" in r for r in s.reasons)


def test_teleop_suspends_the_tracking_checks_but_not_the_payload_limits(geom):
    m = PayloadMonitor(TIGHT, geom)
    far = (0.2, 5.0)                      # tracking errors far past STOP while a person drives
    s = m.update(0.0, side_by_side(), (0.0, 0.0), (True, True), (0.0, 0.0), far, teleop=True)
    assert s.level == SafetyLevel.OK and s.teleop
    s = m.update(0.1, side_by_side(gap=D + 0.1), (0.1, 0.1), (True, True), (0.1, 0.1), far,
                 teleop=True)
    assert s.level == SafetyLevel.STOP and s.latched        # the mount distance still stops
    m2 = PayloadMonitor(TIGHT, geom)
    s = m2.update(0.0, side_by_side(), (0.0, 0.0), (True, True), (0.0, 0.0), far)
    assert s.level == SafetyLevel.STOP                       # the same errors in auto mode


def test_start_up_settles_before_stops_latch(geom):
    m = PayloadMonitor(SafetyConfig(ready_settle=2.0, **{k: v for k, v in TIGHT_MOUNT.items()
                                                        if k != "ready_settle"}), geom)
    f = Feed(m)
    s = f(0.0, side_by_side())
    assert s.level == SafetyLevel.STOP and not s.latched and not s.ready
    assert any("settling" in r for r in s.reasons)
    # a start-up gap in a pose (stale) does not latch and restarts the settling
    s = f(1.0, side_by_side(), pose_stamps=(0.0, 1.0))
    assert s.level == SafetyLevel.STOP and not s.latched
    s = f(2.5, side_by_side())
    assert not s.ready
    s = f(4.6, side_by_side())
    assert s.ready and s.level == SafetyLevel.OK
    s = f(5.0, side_by_side(), pose_stamps=(4.0, 5.0))       # after start-up a gap latches
    assert s.level == SafetyLevel.STOP and s.latched


def test_latch_from_outside_needs_clear(geom):
    m = PayloadMonitor(TIGHT, geom)
    m.latch(0.0, "payload_monitor restarted while the team ran")
    s = Feed(m)(0.1, side_by_side())
    assert s.level == SafetyLevel.STOP and s.latched and "restarted" in " ".join(s.reasons)
    assert m.clear(0.1)[0]
    assert Feed(m)(0.2, side_by_side()).level == SafetyLevel.OK


def test_operator_stop_latches_adds_to_a_latched_one_and_clears(geom):
    m = PayloadMonitor(TIGHT, geom)
    feed = Feed(m)
    assert feed(0.0, side_by_side()).level == SafetyLevel.OK
    m.operator_stop(0.05, "operator STOP (/team/stop)")
    s = feed(0.1, side_by_side())
    assert s.level == SafetyLevel.STOP and s.latched and "operator STOP" in " ".join(s.reasons)
    m.operator_stop(0.12, "operator STOP (/team/stop)")     # pressed twice: one reason
    m.operator_stop(0.13, "operator STOP (keyboard)")
    s = feed(0.15, side_by_side())
    assert " ".join(s.reasons).count("operator STOP (/team/stop)") == 1
    assert "keyboard" in " ".join(s.reasons)
    assert m.clear(0.15)[0]
    assert feed(0.2, side_by_side()).level == SafetyLevel.OK
