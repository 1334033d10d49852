"""cqtd.tracking.reference and cqtd.tracking.controller: the per-robot lower level (Eqs. 5-6)."""

import math

import numpy as np
import pytest
import yaml
from pydantic import ValidationError

from cqtd.angles import angle_diff, wrap_angle
from cqtd.planning.base import Plan
from cqtd.team.timing import segment_velocities
from cqtd.tracking.controller import BodyFrameTracker, TrackerConfig, TrackerNodeConfig
from cqtd.tracking.reference import (distance_to_reference, extrapolate_t_ref, sample_plan)

from repo_paths import ROOT

TRACKER_YAML = ROOT / "catkin_ws" / "src" / "cqtd_ros1" / "config" / "tracker.yaml"
LIMITS = np.array([0.50, 0.25, 0.50])


def random_plan(rng, n=6):
    times = np.concatenate([[0.0], np.cumsum(rng.uniform(0.5, 2.0, n - 1))])
    xy = np.cumsum(rng.uniform(-0.3, 0.3, (n, 2, 2)), axis=0)
    yaw = wrap_angle(np.cumsum(rng.uniform(-0.4, 0.4, (n, 2)), axis=0) + 3.0)  # crosses +-pi
    return Plan(times, xy, yaw)


# ---- reference ---------------------------------------------------------------------------------
def test_reference_is_exact_at_the_states():
    rng = np.random.default_rng(0)
    plan = random_plan(rng)
    for k, t in enumerate(plan.times):
        ref = sample_plan(plan, t)
        np.testing.assert_array_equal(ref.xy, plan.robots_xy[k])
        np.testing.assert_allclose(angle_diff(ref.yaw, plan.robot_yaw[k]), 0.0, atol=1e-12)
        assert ref.segment == min(k, len(plan) - 2)


def test_reference_is_linear_between_states_and_turns_the_shorter_way():
    times = np.array([0.0, 2.0])
    xy = np.array([[[0.0, 0.0], [0.0, 1.2]], [[1.0, 0.4], [1.0, 1.6]]])
    yaw = np.array([[3.0, -0.2], [-3.0, 0.2]])   # robot 1 crosses +-pi: 0.283 rad, not 6 rad
    plan = Plan(times, xy, yaw)
    for s in (0.25, 0.5, 0.75):
        ref = sample_plan(plan, 2.0 * s)
        np.testing.assert_allclose(ref.xy, (1 - s) * xy[0] + s * xy[1], atol=1e-12)
        short = 2 * math.pi - 6.0
        np.testing.assert_allclose(angle_diff(ref.yaw[0], 3.0 + s * short), 0.0, atol=1e-12)
        np.testing.assert_allclose(ref.yaw[1], -0.2 + 0.4 * s, atol=1e-12)
        assert ref.segment == 0


def test_reference_time_is_clamped_and_holds_still_at_the_end():
    plan = random_plan(np.random.default_rng(1))
    before, after = sample_plan(plan, -5.0), sample_plan(plan, plan.duration + 5.0)
    np.testing.assert_array_equal(before.xy, plan.robots_xy[0])
    np.testing.assert_array_equal(after.xy, plan.robots_xy[-1])
    assert after.t == plan.duration and after.stationary
    assert not before.stationary
    np.testing.assert_array_equal(after.velocity, np.zeros((2, 3)))


def test_feed_forward_is_segment_displacement_over_dt_in_the_body_frame():
    rng = np.random.default_rng(2)
    plan = random_plan(rng)
    xy, yaw, times = plan.robots_xy, plan.robot_yaw, plan.times
    expected = segment_velocities(xy[:-1], yaw[:-1], xy[1:], yaw[1:], np.diff(times))  # SPEC 5.2
    for k in range(len(plan) - 1):
        ref = sample_plan(plan, times[k])   # at the segment's start: heading = yaw[k]
        np.testing.assert_allclose(ref.velocity, expected[k], atol=1e-12)
        # inside the segment: the same world velocity, seen from the current reference heading
        t = times[k] + 0.4 * (times[k + 1] - times[k])
        ref = sample_plan(plan, t)
        v_world = (xy[k + 1] - xy[k]) / (times[k + 1] - times[k])
        c, s = np.cos(ref.yaw), np.sin(ref.yaw)
        back = np.stack([c * ref.velocity[:, 0] - s * ref.velocity[:, 1],
                         s * ref.velocity[:, 0] + c * ref.velocity[:, 1]], axis=-1)
        np.testing.assert_allclose(back, v_world, atol=1e-12)
        np.testing.assert_allclose(ref.velocity[:, 2], expected[k][:, 2], atol=1e-12)


def test_preview_takes_the_velocity_ahead_in_the_frame_of_now():
    rng = np.random.default_rng(3)
    plan = random_plan(rng)
    xy, yaw, times = plan.robots_xy, plan.robot_yaw, plan.times
    t = times[1] - 0.1                        # 0.1 s before the corner at state 1
    now, ahead = sample_plan(plan, t), sample_plan(plan, t, preview=0.3)
    np.testing.assert_array_equal(ahead.xy, now.xy)      # the position is not previewed
    np.testing.assert_array_equal(ahead.yaw, now.yaw)
    assert ahead.segment == now.segment == 0
    v_world = (xy[2] - xy[1]) / (times[2] - times[1])    # segment 1's world velocity ...
    c, s = np.cos(now.yaw), np.sin(now.yaw)               # ... in the body frame of now
    back = np.stack([c * ahead.velocity[:, 0] - s * ahead.velocity[:, 1],
                     s * ahead.velocity[:, 0] + c * ahead.velocity[:, 1]], axis=-1)
    np.testing.assert_allclose(back, v_world, atol=1e-12)
    np.testing.assert_allclose(ahead.velocity[:, 2],
                               angle_diff(yaw[2], yaw[1]) / (times[2] - times[1]), atol=1e-12)
    within = sample_plan(plan, times[0] + 0.01, preview=0.05)   # still segment 0 ahead
    np.testing.assert_allclose(within.velocity, sample_plan(plan, times[0] + 0.01).velocity)
    # the end is previewed too: no feed-forward once t + preview reaches it
    assert sample_plan(plan, plan.duration - 0.1, preview=0.2).stationary
    assert not sample_plan(plan, plan.duration - 0.1).stationary
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="preview"):
            sample_plan(plan, t, preview=bad)


def test_one_state_plan_and_distance():
    plan = Plan(np.array([0.0]), np.array([[[1.0, 2.0], [1.0, 3.2]]]), np.array([[0.5, 0.5]]))
    ref = sample_plan(plan, 3.0)
    assert ref.segment == 0 and ref.stationary
    assert distance_to_reference(ref, 1, 4.0, 7.2) == pytest.approx(5.0)
    assert distance_to_reference(ref, 0, 1.0, 2.0) == 0.0
    with pytest.raises(ValueError):
        sample_plan(plan, float("nan"))


def test_progress_extrapolation_and_staleness():
    assert extrapolate_t_ref(2.0, 0.5, 10.0, 10.2, 0.3) == pytest.approx(2.1)
    assert extrapolate_t_ref(2.0, 0.5, 10.0, 10.31, 0.3) is None
    assert extrapolate_t_ref(2.0, 1.0, 10.0, 9.9, 0.3) == 2.0   # message from the future


# ---- controller --------------------------------------------------------------------------------
def simulate(tracker, plan, robot, pose, limits, t_end, dt=1.0 / 30.0):
    """Integrate a kinematic robot driven by the tracker; returns (poses, commands, errors)."""
    pose = np.array(pose, dtype=float)
    poses, cmds, errs = [], [], []
    for k in range(int(round(t_end / dt))):
        t = k * dt
        ref = sample_plan(plan, t)
        u = tracker.update(t, ref.xy[robot], ref.yaw[robot], ref.velocity[robot], pose, limits)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        pose = pose + dt * np.array([c * u[0] - s * u[1], s * u[0] + c * u[1], u[2]])
        poses.append(pose.copy())
        cmds.append(u)
        errs.append(distance_to_reference(sample_plan(plan, t + dt), robot, pose[0], pose[1]))
    return np.array(poses), np.array(cmds), np.array(errs)


def straight_plan(speed=0.3, length=3.0, heading=0.0, travel=0.0):
    """Both robots 1.2 m apart, moving `length` m along `travel` (rad) at `speed`, facing `heading`."""
    d = np.array([math.cos(travel), math.sin(travel)]) * length
    xy0 = np.array([[0.0, 0.0], [0.0, 1.2]])
    times = np.array([0.0, length / speed])
    return Plan(times, np.stack([xy0, xy0 + d]), np.full((2, 2), heading))


@pytest.mark.parametrize("travel", [0.0, math.pi / 2])   # walking forward; walking sideways
def test_controller_drives_a_kinematic_robot_onto_a_straight_line(travel):
    speed = 0.3 if travel == 0.0 else 0.15
    plan = straight_plan(speed=speed, travel=travel)
    tracker = BodyFrameTracker(TrackerConfig())
    poses, cmds, errs = simulate(tracker, plan, 0, (-0.2, 0.25, 0.3), LIMITS,
                                 plan.duration + 5.0)
    assert errs[0] > 0.2
    n = len(errs)
    assert errs[n // 2:].max() < 0.05          # on the line from mid-way on
    final = sample_plan(plan, plan.duration)
    assert math.hypot(*(poses[-1, :2] - final.xy[0])) < TrackerConfig().goal_tolerance_xy + 0.01
    assert abs(angle_diff(poses[-1, 2], final.yaw[0])) < 0.05
    assert (np.abs(cmds) <= LIMITS + 1e-12).all()
    np.testing.assert_array_equal(cmds[-1], np.zeros(3))   # at the goal: still


def test_feed_forward_alone_follows_a_turning_plan_exactly():
    """With the robot on the reference, the feed-forward alone keeps it there (no error builds)."""
    plan = Plan(np.array([0.0, 4.0]), np.array([[[0.0, 0.0], [0.0, 1.2]], [[1.0, 0.2], [1.0, 1.4]]]),
                np.array([[0.0, 0.0], [0.3, 0.3]]))
    cfg = TrackerConfig(kp_x=0.0, kp_y=0.0, kp_yaw=0.0, ki=0.0)
    _, _, errs = simulate(BodyFrameTracker(cfg), plan, 1, (0.0, 1.2, 0.0), LIMITS, 3.9,
                          dt=0.002)
    assert errs.max() < 0.005
    # and without feed-forward the same robot falls behind
    cfg_off = TrackerConfig(kp_x=0.0, kp_y=0.0, kp_yaw=0.0, ki=0.0, feed_forward=False)
    _, _, errs_off = simulate(BodyFrameTracker(cfg_off), plan, 1, (0.0, 1.2, 0.0), LIMITS, 3.9)
    assert errs_off.max() > 0.5


def test_commands_stay_within_the_limits_and_keep_their_direction():
    rng = np.random.default_rng(3)
    cfg = TrackerConfig(kp_x=3.0, kp_y=2.0, kp_yaw=1.5, ki=0.0, feed_forward=False)
    for _ in range(300):
        tr = BodyFrameTracker(cfg)
        limits = np.array([rng.uniform(0.3, 1.0), rng.uniform(0.05, 0.3), rng.uniform(0.2, 1.0)])
        pose = rng.uniform(-2, 2, 3)
        ref_xy, ref_yaw = rng.uniform(-2, 2, 2), rng.uniform(-3, 3)
        u = tr.update(0.0, ref_xy, ref_yaw, np.zeros(3), pose, limits)
        assert (np.abs(u) <= limits * (1 + 1e-12)).all()
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = ref_xy - pose[:2]
        raw = np.array([3.0 * (c * dx + s * dy), 2.0 * (-s * dx + c * dy),
                        1.5 * float(angle_diff(ref_yaw, pose[2]))])
        # same direction: u is a non-negative multiple of the unscaled command
        k = np.dot(u, raw) / np.dot(raw, raw)
        assert k > 0.0
        np.testing.assert_allclose(u, k * raw, atol=1e-12)


def test_errors_are_in_the_body_frame():
    tr = BodyFrameTracker(TrackerConfig(ki=0.0, goal_tolerance_xy=0.0))
    # the reference 0.1 m to the world's +x; the robot faces +y: the reference is on its right
    u = tr.update(0.0, (0.1, 0.0), math.pi / 2, np.zeros(3), (0.0, 0.0, math.pi / 2), LIMITS)
    np.testing.assert_allclose(u, [0.0, -0.1, 0.0], atol=1e-12)


def test_integral_removes_a_constant_disturbance_and_is_bounded():
    """A robot that always drifts 0.05 m/s sideways: P alone leaves an offset, PI removes it
    (measured while the reference moves, i.e. outside the goal's dead band)."""
    plan = straight_plan(speed=0.2, length=3.0)   # 15 s

    def run(ki):
        tr = BodyFrameTracker(TrackerConfig(ki=ki, integral_limit=0.5))
        pose, dt = np.array([0.0, 0.0, 0.0]), 1.0 / 30.0
        late = []
        for k in range(int(14.9 / dt)):
            ref = sample_plan(plan, k * dt)
            u = tr.update(k * dt, ref.xy[0], ref.yaw[0], ref.velocity[0], pose, LIMITS)
            pose = pose + dt * np.array([u[0], u[1] + 0.05, u[2]])   # yaw stays ~0
            assert (np.abs(tr.integral) <= 0.5 + 1e-12).all()
            if k * dt > 10.0:
                late.append(abs(pose[1]))
        return max(late)

    assert run(0.0) > 0.04              # P-only: offset = drift / kp_y
    assert run(0.5) < 0.01              # the integral pulls it back


def test_anti_windup_freezes_the_integral_while_saturated():
    tr = BodyFrameTracker(TrackerConfig(ki=1.0, integral_limit=5.0))
    for k in range(30):   # 3 m behind: saturated the whole time
        tr.update(0.1 * k, (3.0, 0.0), 0.0, np.zeros(3), (0.0, 0.0, 0.0), LIMITS)
        assert tr.saturation > 1.0
    np.testing.assert_array_equal(tr.integral, np.zeros(3))


def test_no_derivative_kick_when_the_reference_jumps():
    cfg = TrackerConfig(kd=0.8, ki=0.0, goal_tolerance_xy=0.0, goal_tolerance_yaw=0.0)
    tr = BodyFrameTracker(cfg)
    tr.update(0.0, (0.0, 0.0), 0.0, np.zeros(3), (0.0, 0.0, 0.0), LIMITS)
    u = tr.update(0.1, (0.1, 0.0), 0.0, np.zeros(3), (0.0, 0.0, 0.0), LIMITS)   # jump 0.1 m
    np.testing.assert_allclose(u, [0.1, 0.0, 0.0], atol=1e-12)    # P only, no kick
    # the robot moving damps: measured 0.1 m/s forward against a still reference
    u = tr.update(0.2, (0.1, 0.0), 0.0, np.zeros(3), (0.01, 0.0, 0.0), LIMITS)
    np.testing.assert_allclose(u, [0.09 - 0.8 * 0.1, 0.0, 0.0], atol=1e-12)


def test_reset_and_gaps_restart_the_integral():
    tr = BodyFrameTracker(TrackerConfig(ki=1.0, max_dt=0.2))
    for k in range(5):
        tr.update(0.1 * k, (0.1, 0.0), 0.0, np.zeros(3), (0.0, 0.0, 0.0), LIMITS)
    assert tr.integral[0] > 0.0
    tr.update(5.0, (0.1, 0.0), 0.0, np.zeros(3), (0.0, 0.0, 0.0), LIMITS)   # a 4.6 s gap
    assert tr.integral[0] == 0.0
    tr.update(5.1, (0.1, 0.0), 0.0, np.zeros(3), (0.0, 0.0, 0.0), LIMITS)
    assert tr.integral[0] > 0.0
    tr.reset()
    np.testing.assert_array_equal(tr.integral, np.zeros(3))


def test_tracker_rejects_non_finite_input():
    tr = BodyFrameTracker()
    with pytest.raises(ValueError):
        tr.update(0.0, (0.0, 0.0), 0.0, np.zeros(3), (float("nan"), 0.0, 0.0), LIMITS)
    with pytest.raises(ValueError):
        tr.update(0.0, (0.0, 0.0), 0.0, np.zeros(3), (0.0, 0.0, 0.0), (0.5, 0.0, 0.5))


# ---- config ------------------------------------------------------------------------------------
def test_tracker_yaml_parses_and_matches_the_model_defaults():
    data = yaml.safe_load(TRACKER_YAML.read_text())
    cfg = TrackerNodeConfig.model_validate(data)
    assert cfg.robot == "" and cfg.calibration_dir == "" and cfg.rate >= 20.0
    assert cfg.gains == TrackerConfig()          # the YAML ships the documented defaults
    assert cfg == TrackerNodeConfig()


def test_config_rejects_unknown_keys_and_bad_values():
    with pytest.raises(ValidationError):
        TrackerNodeConfig.model_validate({"robot_index": 0})      # gone: team.yaml says which
    with pytest.raises(ValidationError):
        TrackerNodeConfig.model_validate({"rate": 10.0})          # below 20 Hz
    with pytest.raises(ValidationError):
        TrackerNodeConfig.model_validate({"calibration_file": "x.yaml"})   # one path only
    with pytest.raises(ValidationError):
        TrackerConfig.model_validate({"kp": 1.0})
    with pytest.raises(ValidationError):
        TrackerConfig.model_validate({"kp_x": "1.0"})                       # strict types


def test_the_gate_judges_its_states_in_order_and_commands_only_while_tracking():
    """cqtd.tracking.gate: what tracker_node and cqtd.execution both run."""
    from cqtd.tracking.gate import Progress, TrackerGate

    gate = TrackerGate(0, TrackerConfig(), np.array([0.5, 0.25, 0.5]), pose_stale_s=0.3,
                       progress_timeout=0.3)
    plan = straight_plan()
    pose = (float(plan.robots_xy[0, 0, 0]), float(plan.robots_xy[0, 0, 1]), 0.0)

    def prog(**kw):
        p = dict(plan_id="p", t_ref=1.0, rate=1.0, active=True, done=False, received=10.0)
        p.update(kw)
        return Progress(**p)

    cases = [((None, None, None, pose, 10.0), "no plan"),
             ((None, "p", prog(), pose, 10.0), "bad plan"),
             ((plan, "p", None, pose, 10.0), "no progress"),
             ((plan, "p", prog(received=9.0), pose, 10.0), "progress stale"),
             ((plan, "p", prog(plan_id="q"), pose, 10.0), "plan_id mismatch"),
             ((plan, "p", prog(done=True), pose, 10.0), "done"),
             ((plan, "p", prog(active=False), pose, 10.0), "inactive"),
             ((plan, "p", prog(), pose, 9.5), "pose stale"),
             ((plan, "p", prog(), pose, 10.0), "tracking")]
    for (p, pid, pr, ps, received), want in cases:
        cmd, err, state = gate.compute(10.05, p, pid, pr, ps, received)
        assert state == want
        assert (np.abs(cmd).sum() > 0) == (want == "tracking"), want
        # the error is known whenever the plan and the clock agree
        assert math.isfinite(err) == (want in ("done", "inactive", "pose stale", "tracking")
                                      or want == "progress stale"), want
