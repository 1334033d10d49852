"""pose_ekf_node's diagnostics judgement (cqtd.estimation.health): OK while fusing odometry and
IMU without an absolute pose; WARN/ERROR naming the sensor when it is stale, gated out, or in a
frame without a transform; ERROR before the filter starts."""

from cqtd.estimation import PoseEkfNodeConfig, Sensor, SensorStats
from cqtd.estimation.health import Level, judge, snapshot

CFG = PoseEkfNodeConfig()
FUSED = {Sensor.ODOM: ("vx", "vy", "yaw_rate"), Sensor.IMU: ("yaw_rate",),
         Sensor.POSE: ("x", "y", "yaw")}


def fresh():
    return {s: SensorStats() for s in Sensor}


def run(stats, before=None, age=None, initialised=True, absolute=False, missing=None, cfg=CFG):
    age = age if age is not None else {Sensor.ODOM: 0.02, Sensor.IMU: 0.01, Sensor.POSE: None}
    return judge(cfg, initialised, absolute, stats, before or fresh(), age, FUSED, missing or {})


def test_odometry_and_imu_without_a_pose_is_ok():
    h = run(fresh())
    assert h.level is Level.OK and h.reasons == ()
    assert h.message.startswith("fusing odom + imu") and "no absolute pose" in h.message


def test_not_started_is_an_error_saying_what_it_waits_for():
    h = run(fresh(), initialised=False, age={s: None for s in Sensor})
    assert h.level is Level.ERROR and "waiting for the first odometry" in h.message
    cfg = PoseEkfNodeConfig.model_validate({"filter": {"initial_pose": {"source": "absolute"}}})
    h = run(fresh(), initialised=False, age={s: None for s in Sensor}, cfg=cfg)
    assert "waiting for the first absolute pose" in h.message


def test_stale_sensors_warn_and_a_lost_pose_warns_but_a_silent_one_does_not():
    h = run(fresh(), age={Sensor.ODOM: 0.02, Sensor.IMU: 2.0, Sensor.POSE: None})
    assert h.level is Level.WARN and "imu stale" in h.message
    h = run(fresh(), age={Sensor.ODOM: 0.02, Sensor.IMU: 0.01, Sensor.POSE: 3.0}, absolute=True)
    assert h.level is Level.WARN and "absolute pose lost" in h.message
    h = run(fresh(), age={Sensor.ODOM: 0.02, Sensor.IMU: 0.01, Sensor.POSE: 0.05}, absolute=True)
    assert h.level is Level.OK and "absolute pose" in h.message


def test_a_gated_out_axis_warns_and_names_the_axis():
    before = fresh()
    now = snapshot(before)
    now[Sensor.ODOM].axis_gated = {"yaw_rate": 40}
    now[Sensor.ODOM].axis_fused = {"vx": 50, "vy": 50, "yaw_rate": 10}
    h = run(now, before)
    assert h.level is Level.WARN and "odom yaw_rate gated out: 40 of 50" in h.message
    # The same counts one period later (nothing new gated): OK again.
    assert run(snapshot(now), now).level is Level.OK
    # A few gated among many: no warning.
    few = snapshot(before)
    few[Sensor.POSE].axis_gated = {"x": 1}
    few[Sensor.POSE].axis_fused = {"x": 9}
    assert run(few, before).level is Level.OK


def test_a_missing_transform_names_the_frame_error_for_odometry():
    before = fresh()
    now = snapshot(before)
    now[Sensor.IMU].no_transform = 100
    h = run(now, before, missing={Sensor.IMU: "go1_a/imu_link"})
    assert h.level is Level.WARN and "no transform from frame 'go1_a/imu_link'" in h.message
    now[Sensor.ODOM].no_transform = 50
    h = run(now, before, missing={Sensor.IMU: "go1_a/imu_link", Sensor.ODOM: "base_footprint"})
    assert h.level is Level.ERROR and h.message.startswith("odom: 50 not fused")


def test_a_gap_between_two_reports_is_reported():
    h = run(fresh(), None, None)
    assert h.level is Level.OK
    age = {Sensor.ODOM: 0.02, Sensor.IMU: 0.01, Sensor.POSE: None}
    h = judge(CFG, True, False, fresh(), fresh(), age, FUSED, {},
              {Sensor.ODOM: 1.02, Sensor.IMU: 0.02})
    assert h.level is Level.WARN and "odom was stale: a gap of 1.0 s" in h.message


def test_adapter_events_are_reported_at_their_level():
    age = {Sensor.ODOM: 0.02, Sensor.IMU: 0.01, Sensor.POSE: None}
    h = judge(CFG, True, False, fresh(), fresh(), age, FUSED, {}, None,
              [(Level.WARN, "clock jumped back 17.0 s: filter restarted")])
    assert h.level is Level.WARN and h.message == "clock jumped back 17.0 s: filter restarted"


def test_a_re_anchoring_is_reported():
    before = fresh()
    now = snapshot(before)
    now[Sensor.POSE].reanchored = 1
    now[Sensor.POSE].last_reanchor_jump = 1.02
    age = {Sensor.ODOM: 0.02, Sensor.IMU: 0.01, Sensor.POSE: 0.05}
    h = judge(CFG, True, True, now, before, age, FUSED, {})
    assert h.level is Level.WARN and "re-anchored: the source jumped 1.02 m" in h.message
