"""The planar pose EKF (cqtd.estimation): start-up without an absolute pose, anchoring, per-axis
fusion and gating (a slip episode), gating, replay of late measurements, covariance behaviour,
bad input, yaw wrap-around, configuration."""

import math
import os

import numpy as np
import pytest
import yaml
from pydantic import ValidationError

from cqtd.estimation import EkfConfig, Outcome, PoseEkfNodeConfig, PoseFilter, Sensor, State
from cqtd.angles import wrap_angle
from cqtd.estimation import planar

from repo_paths import ROOT

CONFIG = os.path.join(ROOT, "catkin_ws", "src", "cqtd_ros1", "config",
                      "ekf.yaml")
POSE_COV = np.diag([1e-3, 1e-3, 1e-3])
ZERO3 = np.zeros((3, 3))


def started(x=0.0, y=0.0, yaw=0.0, t=0.0, cfg=None):
    f = PoseFilter(cfg or EkfConfig())
    assert f.update_pose(t, x, y, yaw, POSE_COV) is Outcome.ACCEPTED
    return f


def truth(t, v=(0.3, 0.05, 0.2), start=(1.0, -2.0, 0.5)):
    """Exact pose at t of a robot with constant body twist v from ``start`` at t = 0."""
    vx, vy, w = v
    x0, y0, th0 = start
    th = th0 + w * t
    # Integral of R(th) (vx, vy) over [0, t] for constant w.
    sx = (math.sin(th) - math.sin(th0)) / w
    cx = (math.cos(th0) - math.cos(th)) / w
    return (x0 + vx * sx - vy * cx, y0 + vx * cx + vy * sx, float(wrap_angle(th)))


def stream(duration, seed=0, v=(0.3, 0.05, 0.2), start=(1.0, -2.0, 0.5)):
    """Time-ordered (stamp, sensor, args) of odometry at 50 Hz, IMU at 100 Hz, poses at 10 Hz,
    with seeded noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(1, int(duration * 100) + 1):
        t = k / 100.0
        out.append((t, Sensor.IMU, (v[2] + rng.normal(0, 0.01), 1e-4)))
        if k % 2 == 0:
            out.append((t, Sensor.ODOM, (tuple(np.add(v, rng.normal(0, 0.03, 3))), ZERO3)))
        if k % 10 == 0:
            x, y, yaw = truth(t, v, start)
            out.append((t, Sensor.POSE, (x + rng.normal(0, 0.01), y + rng.normal(0, 0.01),
                                         yaw + rng.normal(0, 0.01), POSE_COV)))
    return out


def feed(f, item):
    t, sensor, args = item
    if sensor is Sensor.IMU:
        return f.update_imu(t, args[0], args[1])
    if sensor is Sensor.ODOM:
        return f.update_odom(t, args[0], args[1])
    return f.update_pose(t, *args)


def test_initialises_from_the_first_pose_and_not_before():
    f = PoseFilter(EkfConfig())
    assert f.update_odom(0.0, (0.1, 0.0, 0.0), ZERO3) is Outcome.UNINITIALISED
    assert f.update_imu(0.0, 0.1, 1e-4) is Outcome.UNINITIALISED
    assert not f.initialised
    with pytest.raises(RuntimeError):
        f.estimate(0.0)
    assert f.update_pose(1.0, 2.0, 3.0, 0.5, POSE_COV) is Outcome.ACCEPTED
    x, p = f.estimate(1.0)
    assert x[[State.X, State.Y, State.YAW]] == pytest.approx([2.0, 3.0, 0.5])
    assert x[State.VX] == 0.0 and p[State.VX, State.VX] == pytest.approx(0.25)
    assert f.stats[Sensor.ODOM].uninitialised == 1 and f.stats[Sensor.IMU].uninitialised == 1


def test_tracks_a_noisy_turning_robot():
    f = PoseFilter(EkfConfig())
    start = (1.0, -2.0, 0.5)
    f.update_pose(0.0, *start, POSE_COV)
    outcomes, twists = [], []
    for item in stream(5.0, start=start):
        outcomes.append(feed(f, item))
        if item[0] >= 2.0:
            twists.append(f.estimate(item[0])[0][[State.VX, State.VY, State.WZ]])
    assert outcomes.count(Outcome.ACCEPTED) >= 0.99 * len(outcomes)
    x, p = f.estimate(5.0)
    tx, ty, tyaw = truth(5.0, start=start)
    assert math.hypot(x[State.X] - tx, x[State.Y] - ty) < 0.03
    assert abs(wrap_angle(x[State.YAW] - tyaw)) < 0.02
    # The twist estimate is unbiased (its spread is about 0.025 m/s with these noises).
    assert np.mean(twists, axis=0) == pytest.approx([0.3, 0.05, 0.2], abs=0.015)
    assert np.all(np.linalg.eigvalsh(p[:6, :6]) > 0)
    assert p[State.AX, State.AX] == 0.0 and x[State.AX] == 0.0   # ax pinned by default


def test_position_variance_grows_on_odometry_alone_and_shrinks_with_a_pose():
    f = started()
    var = [f.estimate(0.0)[1][State.X, State.X]]
    for k in range(1, 51):
        f.update_odom(k * 0.02, (0.3, 0.0, 0.0), ZERO3)
        if k % 10 == 0:
            var.append(f.estimate(k * 0.02)[1][State.X, State.X])
    assert all(b > a for a, b in zip(var, var[1:])), var
    # Predicting further without any measurement grows it too.
    assert f.estimate(3.0)[1][State.X, State.X] > var[-1]
    before = f.estimate(1.0)[1]
    f.update_pose(1.0, 0.3, 0.0, 0.0, POSE_COV)
    after = f.estimate(1.0)[1]
    assert after[State.X, State.X] < 0.5 * before[State.X, State.X]
    assert after[State.YAW, State.YAW] < before[State.YAW, State.YAW]


def test_an_outlier_pose_is_gated_and_leaves_the_estimate_unchanged():
    f = started(1.0, 1.0, 0.0)
    for k in range(1, 26):
        f.update_odom(k * 0.02, (0.2, 0.0, 0.0), ZERO3)
    x0, p0 = f.estimate(0.5)
    assert f.update_pose(0.5, 6.1, 1.0, 0.0, POSE_COV) is Outcome.GATED
    x1, p1 = f.estimate(0.5)
    np.testing.assert_array_equal(x1, x0)
    np.testing.assert_array_equal(p1, p0)
    assert f.stats[Sensor.POSE].gated == 1
    # A consistent pose (2 cm off) passes the same gate and moves the estimate.
    assert f.update_pose(0.5, 1.12, 1.0, 0.0, POSE_COV) is Outcome.ACCEPTED
    assert f.estimate(0.5)[0][State.X] != x0[State.X]


def test_an_outlier_twist_is_gated():
    f = started()
    for k in range(1, 11):
        assert f.update_odom(k * 0.02, (0.2, 0.0, 0.0), ZERO3) is Outcome.ACCEPTED
    # Per axis: the 8 m/s forward speed is gated, the plausible v_y and omega are fused.
    assert f.update_odom(0.22, (8.0, 0.0, 0.0), ZERO3) is Outcome.PARTIAL
    assert f.stats[Sensor.ODOM].axis_gated == {"vx": 1}
    assert f.update_odom(0.24, (8.0, 5.0, 7.0), ZERO3) is Outcome.GATED
    assert f.update_imu(0.24, 9.0, 1e-4) is Outcome.GATED
    assert f.estimate(0.24)[0][State.VX] == pytest.approx(0.2, abs=0.05)


def test_gate_probability_one_disables_gating():
    cfg = EkfConfig.model_validate({"pose": {"gate_probability": 1.0}})
    f = started(cfg=cfg)
    assert f.update_pose(0.1, 50.0, 0.0, 0.0, POSE_COV) is Outcome.ACCEPTED


def test_a_late_measurement_is_replayed_to_the_in_order_result():
    items = stream(1.5, seed=3)
    in_order = started(1.0, -2.0, 0.5)
    for item in items:
        feed(in_order, item)
    # The same measurements with one pose (t = 1.2) and one odometry (t = 1.0) arriving late.
    late_pose = next(i for i in items if i[1] is Sensor.POSE and abs(i[0] - 1.2) < 1e-9)
    late_odom = next(i for i in items if i[1] is Sensor.ODOM and abs(i[0] - 1.0) < 1e-9)
    shuffled = [i for i in items if i is not late_pose and i is not late_odom]
    shuffled.append(late_pose)
    shuffled.insert(shuffled.index(next(i for i in shuffled if i[0] > 1.15)), late_odom)
    replayed = started(1.0, -2.0, 0.5)
    for item in shuffled:
        feed(replayed, item)
    assert replayed.stats[Sensor.POSE].replayed == 1
    assert replayed.stats[Sensor.ODOM].replayed == 1
    xa, pa = in_order.estimate(1.5)
    xb, pb = replayed.estimate(1.5)
    np.testing.assert_allclose(xb, xa, rtol=0, atol=1e-12)
    np.testing.assert_allclose(pb, pa, rtol=0, atol=1e-12)
    # Without the late pose the result differs: the replay did apply it.
    skipped = started(1.0, -2.0, 0.5)
    for item in items:
        if item is not late_pose:
            feed(skipped, item)
    assert not np.allclose(skipped.estimate(1.5)[1], pa, rtol=0, atol=1e-9)


def test_a_measurement_older_than_the_history_is_dropped_not_applied():
    f = started()
    for k in range(1, 101):
        f.update_odom(k * 0.02, (0.2, 0.0, 0.0), ZERO3)   # up to t = 2.0; history 1 s
    x0, p0 = f.estimate(2.0)
    assert f.update_pose(0.8, 0.15, 0.0, 0.0, POSE_COV) is Outcome.LATE
    assert f.update_odom(0.5, (0.0, 0.0, 0.0), ZERO3) is Outcome.LATE
    x1, p1 = f.estimate(2.0)
    np.testing.assert_array_equal(x1, x0)
    np.testing.assert_array_equal(p1, p0)
    assert f.stats[Sensor.POSE].late == 1 and f.stats[Sensor.ODOM].late == 1
    # Inside the window it is accepted (and replayed).
    assert f.update_pose(1.5, 0.3, 0.0, 0.0, POSE_COV) is Outcome.ACCEPTED
    assert f.stats[Sensor.POSE].replayed == 1


def test_measurements_before_the_initialisation_are_late():
    f = started(t=5.0)
    assert f.update_odom(4.9, (0.0, 0.0, 0.0), ZERO3) is Outcome.LATE


def test_future_stamps_are_dropped():
    f = started()
    assert f.update_odom(2.0, (0.0, 0.0, 0.0), ZERO3, now=1.0) is Outcome.FUTURE
    assert f.update_odom(1.2, (0.0, 0.0, 0.0), ZERO3, now=1.0) is Outcome.ACCEPTED
    assert f.time == pytest.approx(1.2)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_rejected(bad):
    f = started()
    f.update_odom(0.1, (0.2, 0.0, 0.0), ZERO3)
    x0, p0 = f.estimate(0.2)
    assert f.update_odom(0.2, (bad, 0.0, 0.0), ZERO3) is Outcome.INVALID
    assert f.update_odom(0.2, (0.2, 0.0, 0.0), np.full((3, 3), bad)) is Outcome.INVALID
    assert f.update_odom(bad, (0.2, 0.0, 0.0), ZERO3) is Outcome.INVALID
    assert f.update_imu(0.2, bad, 1e-4) is Outcome.INVALID
    assert f.update_pose(0.2, 0.0, bad, 0.0, POSE_COV) is Outcome.INVALID
    x1, p1 = f.estimate(0.2)
    np.testing.assert_array_equal(x1, x0)
    np.testing.assert_array_equal(p1, p0)
    assert f.stats[Sensor.ODOM].invalid == 3
    assert f.stats[Sensor.IMU].invalid == 1 and f.stats[Sensor.POSE].invalid == 1
    # A NaN first pose does not initialise.
    g = PoseFilter(EkfConfig())
    assert g.update_pose(0.0, bad, 0.0, 0.0, POSE_COV) is Outcome.INVALID
    assert not g.initialised


def test_an_indefinite_covariance_is_rejected():
    f = started()
    cov = np.array([[1e-2, 1.0, 0.0], [1.0, 1e-2, 0.0], [0.0, 0.0, 1e-2]])
    assert f.update_pose(0.1, 0.0, 0.0, 0.0, cov) is Outcome.INVALID


def test_zero_covariance_uses_the_floor():
    f = started()
    f.update_pose(0.0, 0.0, 0.0, 0.0, ZERO3)
    p = f.estimate(0.0)[1]
    assert p[State.X, State.X] > 0.0 and np.all(np.linalg.eigvalsh(p[:3, :3]) > 0)


def test_yaw_wraps_across_pi():
    # Start just below +pi, turn counter-clockwise through +pi; poses report wrapped yaw.
    f = started(0.0, 0.0, math.pi - 0.05)
    for k in range(1, 101):
        t = k * 0.02
        f.update_odom(t, (0.0, 0.0, 0.1), ZERO3)
        if k % 5 == 0:
            yaw = float(wrap_angle(math.pi - 0.05 + 0.1 * t))
            assert f.update_pose(t, 0.0, 0.0, yaw, POSE_COV) is Outcome.ACCEPTED
    x, _ = f.estimate(2.0)
    expected = wrap_angle(math.pi - 0.05 + 0.2)       # = -pi + 0.15
    assert -math.pi <= x[State.YAW] < math.pi
    assert abs(wrap_angle(x[State.YAW] - expected)) < 0.01
    assert x[State.YAW] < 0.0                                  # wrapped, not ~pi + 0.15
    assert x[State.WZ] == pytest.approx(0.1, abs=0.02)


def test_a_pose_across_the_wrap_is_a_small_residual():
    f = started(0.0, 0.0, math.pi - 0.01)
    # -pi + 0.01 is 0.02 rad away, not 2 pi - 0.02: accepted and barely moves the estimate.
    assert f.update_pose(0.01, 0.0, 0.0, -math.pi + 0.01, POSE_COV) is Outcome.ACCEPTED
    yaw = f.estimate(0.01)[0][State.YAW]
    assert abs(wrap_angle(yaw - math.pi)) < 0.02


def test_imu_orientation_is_used_only_when_configured():
    ignore = started()
    use = started(cfg=EkfConfig.model_validate({"imu": {"fuse": ["yaw", "yaw_rate"]}}))
    for f in (ignore, use):
        assert f.update_imu(0.1, 0.0, 1e-4, yaw=0.05, yaw_var=1e-4) is Outcome.ACCEPTED
    assert ignore.estimate(0.1)[0][State.YAW] == pytest.approx(0.0, abs=1e-9)
    assert use.estimate(0.1)[0][State.YAW] > 0.02


def test_staleness_is_the_age_of_the_last_accepted_measurement():
    f = started(t=1.0)
    f.update_odom(1.5, (0.0, 0.0, 0.0), ZERO3)
    f.update_pose(1.6, 99.0, 0.0, 0.0, POSE_COV)               # gated: not "accepted"
    age = f.staleness(2.0)
    assert age[Sensor.ODOM] == pytest.approx(0.5)
    assert age[Sensor.POSE] == pytest.approx(1.0)
    assert age[Sensor.IMU] is None


def test_estimate_does_not_change_the_filter():
    f = started()
    f.update_odom(0.1, (0.5, 0.0, 0.0), ZERO3)
    a = f.estimate(0.6)
    f.estimate(5.0)
    b = f.estimate(0.6)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[0][State.X] > 0.2                                 # predicted forward at 0.5 m/s


def test_map_to_odom_closes_the_tf_chain():
    rng = np.random.default_rng(1)
    for _ in range(20):
        map_base = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi))
        odom_base = (rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi))
        got = planar.compose(planar.map_to_odom(map_base, odom_base), odom_base)
        assert got[:2] == pytest.approx(map_base[:2], abs=1e-9)
        assert abs(wrap_angle(got[2] - map_base[2])) < 1e-9


def test_covariance_layout_round_trip():
    cov3 = np.array([[1.0, 0.1, 0.2], [0.1, 2.0, 0.3], [0.2, 0.3, 3.0]])
    flat = planar.embed_planar(cov3, 1e6)
    assert flat.shape == (36,) and flat[0] == 1.0 and flat[35] == 3.0 and flat[5] == 0.2
    assert flat[14] == 1e6                                     # z variance
    np.testing.assert_array_equal(planar.planar_block(flat), cov3)


def test_shipped_config_parses_and_names_every_key():
    with open(CONFIG) as fh:
        data = yaml.safe_load(fh)
    cfg = PoseEkfNodeConfig.model_validate(data)
    assert cfg == PoseEkfNodeConfig()                          # the YAML ships the defaults
    assert set(data) == set(PoseEkfNodeConfig.model_fields)
    assert set(data["filter"]) == set(EkfConfig.model_fields)


def test_config_rejects_unknown_keys_and_bad_values():
    with pytest.raises(ValidationError):
        EkfConfig.model_validate({"history_lenght": 1.0})
    with pytest.raises(ValidationError):
        EkfConfig.model_validate({"pose": {"gate_probability": 0.0}})
    with pytest.raises(ValidationError):
        PoseEkfNodeConfig.model_validate({"publish_rate": -1.0})


# --- start-up without an absolute pose, anchoring -------------------------------------------
def test_starts_from_the_first_odometry_pose_without_an_absolute_pose():
    f = PoseFilter(EkfConfig())                      # initial_pose.source: odometry (default)
    assert f.update_imu(0.0, 0.1, 1e-4) is Outcome.UNINITIALISED
    assert f.update_odom(0.0, (0.3, 0.0, 0.1), ZERO3) is Outcome.UNINITIALISED   # no raw pose
    assert f.update_odom(0.02, (0.3, 0.0, 0.1), ZERO3, pose=(1.0, 2.0, 0.5)) is Outcome.ACCEPTED
    assert f.initialised and not f.has_absolute
    x, p = f.estimate(0.02)
    assert x[[State.X, State.Y, State.YAW]] == pytest.approx([1.0, 2.0, 0.5])
    assert x[State.VX] > 0.2                          # the first twist is fused too
    for k in range(2, 51):
        assert f.update_imu(k * 0.02, 0.1, 1e-4) is Outcome.ACCEPTED
        assert f.update_odom(k * 0.02, (0.3, 0.0, 0.1), ZERO3) is Outcome.ACCEPTED
    x, _ = f.estimate(1.0)
    tx, ty, tyaw = truth(0.98, v=(0.3, 0.0, 0.1), start=(1.0, 2.0, 0.5))
    assert math.hypot(x[State.X] - tx, x[State.Y] - ty) < 0.03


def test_starts_at_the_configured_pose():
    cfg = EkfConfig.model_validate({"initial_pose": {"source": "param", "x": 4.0, "y": -1.0,
                                                     "yaw": 1.2}})
    f = PoseFilter(cfg)
    assert f.update_odom(0.0, (0.0, 0.0, 0.0), ZERO3, pose=(9.0, 9.0, 0.0)) is Outcome.ACCEPTED
    assert f.estimate(0.0)[0][[State.X, State.Y, State.YAW]] == pytest.approx([4.0, -1.0, 1.2])


def test_source_absolute_waits_for_a_pose():
    f = PoseFilter(EkfConfig.model_validate({"initial_pose": {"source": "absolute"}}))
    assert f.update_odom(0.0, (0.3, 0.0, 0.0), ZERO3, pose=(0.0, 0.0, 0.0)) \
        is Outcome.UNINITIALISED
    assert f.update_pose(0.1, 3.0, 2.0, 1.0, POSE_COV) is Outcome.ACCEPTED
    assert f.has_absolute


def test_the_first_absolute_pose_anchors_a_filter_started_from_odometry():
    f = PoseFilter(EkfConfig())
    f.update_odom(0.0, (0.2, 0.0, 0.0), ZERO3, pose=(0.0, 0.0, 0.0))
    for k in range(1, 11):
        f.update_odom(k * 0.02, (0.2, 0.0, 0.0), ZERO3)
    # 5 m and 1 rad away: far outside the gate, but it is the first absolute pose: taken as is.
    assert f.update_pose(0.2, 5.0, 3.0, 1.0, POSE_COV) is Outcome.ACCEPTED
    x, p = f.estimate(0.2)
    assert x[[State.X, State.Y, State.YAW]] == pytest.approx([5.0, 3.0, 1.0])
    np.testing.assert_allclose(p[:3, :3], POSE_COV)
    assert x[State.VX] == pytest.approx(0.2, abs=0.02)       # the twist is kept
    assert f.has_absolute
    # Later ones are gated as usual.
    assert f.update_pose(0.22, 9.0, 3.0, 1.0, POSE_COV) is Outcome.GATED
    off = PoseFilter(EkfConfig.model_validate({"pose": {"anchor": False}}))
    off.update_odom(0.0, (0.2, 0.0, 0.0), ZERO3, pose=(0.0, 0.0, 0.0))
    assert off.update_pose(0.2, 5.0, 3.0, 1.0, POSE_COV) is Outcome.GATED


# --- per-axis fusion and gating ---------------------------------------------------------------
def _slip_run(cfg, duration=10.0, slip=(3.0, 6.0), wrong_rate=0.6, seed=4):
    """A robot walking straight at 0.4 m/s; between ``slip`` s the leg odometry reports a yaw
    rate ``wrong_rate`` rad/s that the gyro (and the truth) does not have. Returns the filter."""
    rng = np.random.default_rng(seed)
    f = PoseFilter(cfg)
    f.update_odom(0.0, (0.4, 0.0, 0.0), ZERO3, pose=(0.0, 0.0, 0.0))
    for k in range(1, int(duration * 100) + 1):
        t = k / 100.0
        f.update_imu(t, rng.normal(0, 0.005), 2.5e-5)
        if k % 2 == 0:
            w = wrong_rate if slip[0] <= t < slip[1] else 0.0
            f.update_odom(t, (0.4 + rng.normal(0, 0.01), rng.normal(0, 0.01), w + rng.normal(0, 0.01)),
                          np.diag([1e-4, 1e-4, 1e-4]))
    return f


def test_a_slip_episode_gates_the_odometry_yaw_rate_and_keeps_its_forward_speed():
    f = _slip_run(EkfConfig())
    st = f.stats[Sensor.ODOM]
    slipped = 150                                   # 3 s of 50 Hz odometry
    assert st.axis_gated.get("yaw_rate", 0) >= 0.95 * slipped
    assert st.axis_gated.get("vx", 0) == 0 and st.partial >= 0.95 * slipped
    assert f.stats[Sensor.IMU].gated <= 10           # the gyro keeps the yaw
    x, _ = f.estimate(10.0)
    assert x[State.X] == pytest.approx(4.0, abs=0.05) and abs(x[State.Y]) < 0.05
    assert abs(x[State.YAW]) < 0.02
    # Gating the whole message (the old behaviour) drops the good forward speed with it.
    g = _slip_run(EkfConfig.model_validate({"odom": {"gating": "message"}}))
    assert g.stats[Sensor.ODOM].gated >= 0.95 * slipped
    assert g.stats[Sensor.ODOM].axis_gated["vx"] >= 0.95 * slipped


def test_an_axis_left_out_of_fuse_is_not_used():
    cfg = EkfConfig.model_validate({"odom": {"fuse": ["vx", "vy"]}})
    f = started(cfg=cfg)
    for k in range(1, 26):
        f.update_odom(k * 0.02, (0.2, 0.0, 1.0), ZERO3)      # a yaw rate nobody fuses
    x, _ = f.estimate(0.5)
    assert x[State.WZ] == 0.0 and x[State.YAW] == 0.0
    assert f.stats[Sensor.ODOM].axis_fused == {"vx": 25, "vy": 25}
    # A sensor that fuses nothing it was given: "empty".
    none = PoseFilter(EkfConfig.model_validate({"imu": {"fuse": ["yaw"]}}))
    none.update_pose(0.0, 0.0, 0.0, 0.0, POSE_COV)
    assert none.update_imu(0.1, 0.3, 1e-4) is Outcome.EMPTY       # no orientation given


def test_a_variance_override_replaces_the_message_covariance():
    def after_one(cfg):
        f = started(cfg=cfg)
        f.update_odom(0.02, (1.0, 0.0, 0.0), np.diag([1e-6, 1e-6, 1e-6]))
        return f.estimate(0.02)[0][State.VX]
    trusting = after_one(EkfConfig.model_validate({"odom": {"gate_probability": 1.0}}))
    overridden = after_one(EkfConfig.model_validate(
        {"odom": {"gate_probability": 1.0, "variance_override": {"vx": 1.0}}}))
    assert trusting > 0.95 and overridden < 0.3


def test_imu_acceleration_drives_the_speed_when_fused():
    cfg = EkfConfig.model_validate({"imu": {"fuse": ["yaw_rate", "ax"]},
                                    "process_noise": {"ax": 5.0},
                                    "initial_velocity_variance": {"vx": 0.25, "vy": 0.25,
                                                                  "yaw_rate": 0.25, "ax": 1.0}})
    f = started(cfg=cfg)
    for k in range(1, 101):
        f.update_imu(k * 0.01, 0.0, 1e-4, ax=0.5, ax_var=1e-2)
    x, _ = f.estimate(1.0)
    assert x[State.AX] == pytest.approx(0.5, abs=0.1)
    assert x[State.VX] == pytest.approx(0.5, abs=0.15)       # integrated 1 s of 0.5 m/s^2


def test_config_rejects_axes_a_sensor_cannot_measure():
    for bad in ({"odom": {"fuse": ["x"]}}, {"imu": {"fuse": ["vx"]}},
                {"pose": {"fuse": ["yaw_rate"]}}, {"odom": {"fuse": ["vx", "vx"]}},
                {"odom": {"variance_override": {"yaw": 1.0}}},
                {"odom": {"variance_floor": {"vx": 1e-3}}},          # vy, yaw_rate missing
                {"imu": {"fuse": ["ax"]}},                          # ax could never move
                {"initial_pose": {"source": "gps"}}):
        with pytest.raises(ValidationError):
            EkfConfig.model_validate(bad)


def test_the_gyro_bias_is_learnt_at_rest_and_removed():
    rng = np.random.default_rng(9)
    bias = 0.004

    def run(cfg):
        f = PoseFilter(cfg)
        f.update_odom(0.0, (0.0, 0.0, 0.0), ZERO3, pose=(0.0, 0.0, 0.0))
        for k in range(1, 2001):                    # 2 s standing, then 18 s straight at 0.4 m/s
            t = k / 100.0
            v = 0.0 if t < 2.0 else 0.4
            f.update_imu(t, bias + rng.normal(0, 0.005), 2.5e-5)
            if k % 2 == 0:
                f.update_odom(t, (v, 0.0, 0.0), np.diag([1e-4, 1e-4, 1e-2]))
        return f
    learnt = run(EkfConfig())
    assert learnt.gyro_bias == pytest.approx(bias, abs=0.001) and learnt.gyro_bias_samples >= 150
    assert abs(learnt.estimate(20.0)[0][State.YAW]) < 0.01
    cfg = EkfConfig.model_validate({"imu": {"bias_at_rest": False}})
    raw = run(cfg)
    assert raw.gyro_bias == 0.0
    assert abs(raw.estimate(20.0)[0][State.YAW]) > 0.03      # ~ the bias integrated over 18 s


def test_differential_odometry_fuses_the_pose_change_as_the_twist():
    cfg = EkfConfig.model_validate({"odom": {"differential": True}})
    f = PoseFilter(cfg)
    start = (1.0, -2.0, 0.5)
    v = (0.3, 0.05, 0.2)
    # A driver that publishes its pose but a zero twist: the twist comes from the pose change.
    assert f.update_odom(0.0, (0.0, 0.0, 0.0), ZERO3, pose=start) is Outcome.ACCEPTED
    assert f.initialised
    for k in range(1, 251):
        t = k * 0.02
        assert f.update_odom(t, (0.0, 0.0, 0.0), ZERO3, pose=truth(t, v, start)) \
            is Outcome.ACCEPTED
    x, _ = f.estimate(5.0)
    tx, ty, tyaw = truth(5.0, v, start)
    assert math.hypot(x[State.X] - tx, x[State.Y] - ty) < 0.02
    assert abs(wrap_angle(x[State.YAW] - tyaw)) < 0.01
    assert x[[State.VX, State.VY, State.WZ]] == pytest.approx(v, abs=0.01)
    # Out of order (not newer than the previous pose): nothing to fuse.
    assert f.update_odom(4.99, (0.0, 0.0, 0.0), ZERO3, pose=truth(4.99, v, start)) \
        is Outcome.EMPTY



def test_a_future_stamped_pose_does_not_stop_differential_odometry():
    """One odometry message stamped 10 s ahead (a driver's clock glitch) is refused as FUTURE
    and must not become the pose the next differences are taken from: the messages after it
    (stamped before it) still fuse."""
    cfg = EkfConfig.model_validate({"odom": {"differential": True}})
    f = PoseFilter(cfg)
    start, v = (0.0, 0.0, 0.0), (0.3, 0.0, 0.1)
    for k in range(0, 51):
        t = k * 0.02
        f.update_odom(t, (0.0, 0.0, 0.0), ZERO3, now=t, pose=truth(t, v, start))
    assert f.update_odom(11.0, (0.0, 0.0, 0.0), ZERO3, now=1.0, pose=truth(11.0, v, start)) \
        is Outcome.FUTURE
    for k in range(51, 101):
        t = k * 0.02
        assert f.update_odom(t, (0.0, 0.0, 0.0), ZERO3, now=t, pose=truth(t, v, start)) \
            is Outcome.ACCEPTED, t
    x, _ = f.estimate(2.0)
    assert x[State.X] == pytest.approx(truth(2.0, v, start)[0], abs=0.02)

def _pose_run(cfg, shift):
    """A robot at 0.2 m/s with poses at 10 Hz; from t = 2 s the pose source reports
    ``shift(k)`` m off in x (k: the pose's number since then)."""
    f = PoseFilter(cfg)
    f.update_pose(0.0, 0.0, 0.0, 0.0, POSE_COV)
    outcomes = []
    for k in range(1, 301):
        t = k * 0.02
        f.update_odom(t, (0.2, 0.0, 0.0), np.diag([1e-4, 1e-4, 1e-4]))
        if k % 5 == 0:
            dx = shift(k // 5 - 20) if t >= 2.0 else 0.0
            outcomes.append(f.update_pose(t, 0.2 * t + dx, 0.0, 0.0, POSE_COV))
    return f, outcomes


def test_a_jumped_pose_source_re_anchors_only_when_asked_and_consistent():
    jump = lambda k: 1.0                                    # noqa: E731
    never, _ = _pose_run(EkfConfig(), jump)
    assert never.stats[Sensor.POSE].reanchored == 0
    assert never.estimate(6.0)[0][State.X] == pytest.approx(1.2, abs=0.05)   # stays on odometry
    cfg = EkfConfig.model_validate({"pose": {"reanchor_after": 2.0}})
    f, outcomes = _pose_run(cfg, jump)
    st = f.stats[Sensor.POSE]
    assert st.reanchored == 1 and st.last_reanchor_jump == pytest.approx(1.0, abs=0.1)
    assert f.estimate(6.0)[0][State.X] == pytest.approx(2.2, abs=0.05)     # on the source
    assert outcomes[-1] is Outcome.ACCEPTED                  # fused again after the jump
    # Outliers that do not agree with each other (+-1 m alternately) never re-anchor.
    g, _ = _pose_run(cfg, lambda k: 1.0 if k % 2 else -1.0)
    assert g.stats[Sensor.POSE].reanchored == 0
    assert g.estimate(6.0)[0][State.X] == pytest.approx(1.2, abs=0.05)


def _cfg(**filter_keys):
    return EkfConfig.model_validate(filter_keys)


def test_resume_starts_at_the_previous_map_to_odom_composed_with_the_raw_pose():
    # A respawned node: the previous instance had map -> odom = (2, 1, 0.5) and was anchored.
    f = PoseFilter(_cfg(initial_pose={"source": "param", "x": 9.0, "y": 9.0, "yaw": 0.0}))
    f.resume((2.0, 1.0, 0.5), True, gyro_bias=0.003, gyro_bias_samples=40)
    raw = (1.0, 0.0, 0.2)
    assert f.update_odom(5.0, (0.3, 0.0, 0.0), ZERO3, pose=raw) is Outcome.ACCEPTED
    x, _ = f.estimate(5.0)
    want = planar.compose((2.0, 1.0, 0.5), raw)            # not the param start (9, 9)
    assert x[:3] == pytest.approx(want, abs=1e-9)
    assert f.has_absolute and f.gyro_bias == pytest.approx(0.003)
    # Without a raw pose it waits; after a reset it starts as configured again.
    g = PoseFilter(_cfg(initial_pose={"source": "absolute"}))
    g.resume((2.0, 1.0, 0.5), False)
    assert g.update_odom(5.0, (0.3, 0.0, 0.0), ZERO3) is Outcome.UNINITIALISED
    g.reset()
    assert g.update_odom(5.1, (0.3, 0.0, 0.0), ZERO3, pose=raw) is Outcome.UNINITIALISED
    with pytest.raises(ValueError, match="has started"):
        f.resume((0.0, 0.0, 0.0), False)
    with pytest.raises(ValueError, match="not finite"):
        PoseFilter(_cfg()).resume((0.0, math.nan, 0.0), False)


def test_the_odom_instance_refuses_an_absolute_pose_and_other_starts():
    assert PoseEkfNodeConfig.model_validate(
        {"instance": "odom", "filter": {"pose": {"fuse": []}}}).instance == "odom"
    with pytest.raises(ValidationError, match="pose/fuse"):
        PoseEkfNodeConfig.model_validate({"instance": "odom"})
    with pytest.raises(ValidationError, match="initial_pose/source must be odometry"):
        PoseEkfNodeConfig.model_validate({"instance": "odom", "filter": {
            "pose": {"fuse": []}, "initial_pose": {"source": "param"}}})
    with pytest.raises(ValidationError, match="instance"):
        PoseEkfNodeConfig.model_validate({"instance": "both"})
