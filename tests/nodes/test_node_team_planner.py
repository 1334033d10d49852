"""team_planner_node against the real roscore: goals through the action, plans on a file or a
GridMap topic, the shared progress clock, and bad input (goal off the map, all-NaN map)."""

import math
import os
import re

import actionlib
import numpy as np
import pytest
import rospy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Pose2D
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2

from cqtd.checking.checker import check_plan
from cqtd.io.task_file import Task, save_tasks
from cqtd.tracking.reference import sample_plan
from cqtd.team.kinematics import mounts_from_payload
from cqtd.terrain.elevation_map import ElevationMap
from cqtd_ros1.conversions import msg_to_plan, quaternion_from_yaw
from cqtd_ros1.gridmap import elevation_map_to_grid_map, grid_map_class
from cqtd_ros1.msg import SafetyStatus, TeamPlan, TeamProgress, TransportAction, TransportGoal
from ros_harness import REPO, Recorder, wait_for

CONFIG = os.path.join(REPO, "catkin_ws", "src", "cqtd_ros1", "config", "planner.yaml")
START = (2.0, 4.0, math.pi / 2)      # payload x, y, psi: side-by-side, facing -x ... +x
GOAL = (6.0, 4.0)


def flat_map(nan: bool = False) -> ElevationMap:
    h = np.zeros((80, 100), np.float32)
    if nan:
        h[:] = np.nan
    return ElevationMap(h, 0.1, (0.05, 0.05))


class Team:
    """Publishes both robots' fused odometry and the safety status, like the real graph."""

    def __init__(self, ns: str, geom, xy, yaw):
        self.pubs = [rospy.Publisher("%s/go1_%s/odometry/filtered" % (ns, r), Odometry,
                                     queue_size=5) for r in "ab"]
        self.safety = rospy.Publisher(ns + "/team/safety", SafetyStatus, queue_size=5)
        self.xy, self.yaw = np.array(xy, dtype=float), np.array(yaw, dtype=float)
        self.timer = rospy.Timer(rospy.Duration(0.05), self._tick)

    def _tick(self, _evt):
        for i, pub in enumerate(self.pubs):
            m = Odometry()
            m.header.stamp = rospy.Time.now()
            m.header.frame_id = "map"
            m.pose.pose.position.x, m.pose.pose.position.y = self.xy[i]
            m.pose.pose.orientation = quaternion_from_yaw(self.yaw[i])
            pub.publish(m)
        s = SafetyStatus()
        s.header.stamp = rospy.Time.now()
        s.level = SafetyStatus.OK
        self.safety.publish(s)

    def stop(self):
        self.timer.shutdown()


def start_planner(ros_master, ns, env=None, **overrides):
    with open(CONFIG) as f:
        params = yaml.safe_load(f)
    params.update(overrides)
    rospy.set_param(ns + "/team/team_planner", params)
    return ros_master.start_node("cqtd_ros1", "team_planner_node", "team_planner", ns + "/team",
                                 env=env)


@pytest.fixture
def map_file(tmp_path):
    path = str(tmp_path / "flat.npz")
    save_tasks(path, flat_map(), [Task(START, GOAL + (float("nan"),), (0.0, 0.0))])
    return path


def _client(ns):
    client = actionlib.SimpleActionClient(ns + "/team/transport", TransportAction)
    assert client.wait_for_server(rospy.Duration(20.0)), "no transport action server"
    return client


def test_plans_follows_the_clock_and_succeeds(ros_master, geom, map_file):
    ns = "/t_planner_ok"
    xy = mounts_from_payload(np.array([START[:2]]), np.array([START[2]]), 1.2)[0]
    team = Team(ns, geom, xy, [START[2] + math.pi / 2] * 2)
    plans = Recorder(ns + "/team/plan", TeamPlan)
    progress = Recorder(ns + "/team/progress", TeamProgress)
    proc = start_planner(ros_master, ns, map_file=map_file,
                         planner_settings={"candidates": 4, "repair_rounds": 2})
    try:
        client = _client(ns)
        client.send_goal(TransportGoal(payload_goal=Pose2D(GOAL[0], GOAL[1], 0.0), any_yaw=True))
        wait_for(lambda: plans.last is not None, 20.0, "a plan")
        assert plans.last.planner == "cqtd"
        # the plan says what made it (cqtd.planning.base.plan_source of its info)
        assert re.match(r"made by: (sample|route|repair|astar)", plans.last.message), \
            plans.last.message
        plan = msg_to_plan(plans.last)
        task = Task(START, GOAL + (float("nan"),), (START[2] + math.pi / 2,) * 2)
        assert check_plan(flat_map(), geom, task, plan).valid
        # Move the team along its reference: the shared clock advances, then the goal is done.
        wait_for(lambda: progress.last is not None and progress.last.active
                 and progress.last.plan_id == plans.last.plan_id, 10.0, "active progress")
        deadline = rospy.get_time() + 40.0
        while client.get_state() in (0, 1) and rospy.get_time() < deadline:  # PENDING, ACTIVE
            ref = sample_plan(plan, progress.last.t_ref + 0.05)
            team.xy, team.yaw = ref.xy.copy(), ref.yaw.copy()
            rospy.sleep(0.05)
        assert progress.last.t_ref > 0.5
        assert len(plans.msgs) == 1, "following the reference needs no replan"
        assert client.wait_for_result(rospy.Duration(10.0))
        result = client.get_result()
        assert result.success, result.message
        assert result.path_length > 3.0
    finally:
        team.stop()
        ros_master.stop_node(proc)


def test_goal_off_the_map_is_aborted_with_a_reason(ros_master, geom, map_file):
    ns = "/t_planner_off"
    xy = mounts_from_payload(np.array([START[:2]]), np.array([START[2]]), 1.2)[0]
    team = Team(ns, geom, xy, [START[2] + math.pi / 2] * 2)
    proc = start_planner(ros_master, ns, map_file=map_file)
    try:
        client = _client(ns)
        client.send_goal(TransportGoal(payload_goal=Pose2D(50.0, 4.0, 0.0), any_yaw=True))
        assert client.wait_for_result(rospy.Duration(20.0))
        result = client.get_result()
        assert not result.success
        assert "off the map" in result.message
        assert proc.poll() is None, "the node must keep running"
    finally:
        team.stop()
        ros_master.stop_node(proc)


def test_grid_map_topic_and_an_all_nan_map(ros_master, geom):
    ns = "/t_planner_grid"
    xy = mounts_from_payload(np.array([START[:2]]), np.array([START[2]]), 1.2)[0]
    team = Team(ns, geom, xy, [START[2] + math.pi / 2] * 2)
    pub = rospy.Publisher(ns + "/elevation_map", grid_map_class(), queue_size=1, latch=True)
    plans = Recorder(ns + "/team/plan", TeamPlan)
    proc = start_planner(ros_master, ns, map_topic=ns + "/elevation_map", wait_for_inputs=2.0)
    try:
        client = _client(ns)
        pub.publish(elevation_map_to_grid_map(flat_map(nan=True)))
        client.send_goal(TransportGoal(payload_goal=Pose2D(GOAL[0], GOAL[1], 0.0), any_yaw=True))
        assert client.wait_for_result(rospy.Duration(20.0))
        assert not client.get_result().success
        assert "all NaN" in client.get_result().message
        pub.publish(elevation_map_to_grid_map(flat_map(), layer="height"))  # wrong layer
        rospy.sleep(0.5)
        client.send_goal(TransportGoal(payload_goal=Pose2D(GOAL[0], GOAL[1], 0.0), any_yaw=True))
        assert client.wait_for_result(rospy.Duration(20.0))
        assert "no layer 'elevation'" in client.get_result().message
        pub.publish(elevation_map_to_grid_map(flat_map()))
        rospy.sleep(0.5)
        client.send_goal(TransportGoal(payload_goal=Pose2D(GOAL[0], GOAL[1], 0.0), any_yaw=True))
        wait_for(lambda: plans.last is not None, 20.0, "a plan from the GridMap")
        assert len(plans.last.times) >= 2
        client.cancel_goal()
        assert proc.poll() is None
    finally:
        team.stop()
        ros_master.stop_node(proc)


def test_teleop_hand_back_replans_from_where_the_team_is(ros_master, geom, map_file):
    from std_msgs.msg import String

    ns = "/t_planner_handback"
    xy = mounts_from_payload(np.array([START[:2]]), np.array([START[2]]), 1.2)[0]
    team = Team(ns, geom, xy, [START[2] + math.pi / 2] * 2)
    plans = Recorder(ns + "/team/plan", TeamPlan)
    mux = rospy.Publisher(ns + "/go1_a/mux/active", String, queue_size=5, latch=True)
    proc = start_planner(ros_master, ns, map_file=map_file, replan_cooldown=0.5)
    try:
        client = _client(ns)
        client.send_goal(TransportGoal(payload_goal=Pose2D(GOAL[0], GOAL[1], 0.0), any_yaw=True))
        wait_for(lambda: plans.last is not None, 20.0, "the first plan")
        # The operator drives the team 0.3 m sideways by teleop, then releases it.
        mux.publish(String("teleop"))
        team.xy = team.xy + np.array([0.0, 0.3])
        rospy.sleep(0.5)
        mux.publish(String("auto"))
        wait_for(lambda: len(plans.msgs) >= 2, 20.0, "a replan after the hand-back")
        new = plans.last
        assert "teleop handed back" in new.message
        assert new.robot1[0].y == pytest.approx(team.xy[0][1], abs=1e-6)   # from where it is
        client.cancel_goal()
    finally:
        team.stop()
        ros_master.stop_node(proc)


def test_a_missing_model_is_reported_and_astar_plans_instead(ros_master, geom, map_file,
                                                             tmp_path):
    ns = "/t_planner_no_model"
    xy = mounts_from_payload(np.array([START[:2]]), np.array([START[2]]), 1.2)[0]
    team = Team(ns, geom, xy, [START[2] + math.pi / 2] * 2)
    plans = Recorder(ns + "/team/plan", TeamPlan)
    diags = Recorder("/diagnostics", DiagnosticArray)
    proc = start_planner(ros_master, ns, env={"CQTD_MODELS_DIR": str(tmp_path / "empty")},
                         map_file=map_file, planner="cqtd")
    client = None
    try:
        def warned():
            return any(st.name == "team_planner" and "unavailable" in st.message
                       and "no such checkpoint folder" in st.message
                       and st.level == DiagnosticStatus.WARN
                       for _, m in diags.msgs for st in m.status)
        wait_for(warned, 20.0, "the planner's diagnostics naming the missing model")
        client = _client(ns)
        client.send_goal(TransportGoal(payload_goal=Pose2D(GOAL[0], GOAL[1], 0.0), any_yaw=True))
        wait_for(lambda: plans.last is not None, 20.0, "a plan (from astar)")
        assert plans.last.planner == "astar"
        assert plans.last.message == "", "astar does not say more than its name"
        assert proc.poll() is None, "the node keeps running"
    finally:
        if client is not None:
            client.cancel_all_goals()
        team.stop()
        ros_master.stop_node(proc)


def test_diagnostics_describe_the_map_and_warn_when_it_is_mostly_unknown(ros_master, geom):
    ns = "/t_planner_mapdiag"
    pub = rospy.Publisher(ns + "/elevation_map", grid_map_class(), queue_size=1, latch=True)
    diags = []
    sub = rospy.Subscriber("/diagnostics", DiagnosticArray, lambda m: diags.extend(
        s for s in m.status if s.name == "team_planner" and s.hardware_id == "team"
        and any(v.key == "map_cells" for v in s.values)))
    clouds = Recorder(ns + "/team/map_cloud", PointCloud2)
    proc = start_planner(ros_master, ns, map_topic=ns + "/elevation_map")
    try:
        h = np.zeros((80, 100), np.float32)
        h[:, 20:] = np.nan                               # 20 of 100 columns known
        sparse = ElevationMap(h, 0.1, (0.05, 0.05))
        pub.publish(elevation_map_to_grid_map(sparse))
        wait_for(lambda: any("mostly unknown" in s.message for s in diags), 20.0,
                 "a WARN for the mostly unknown map")
        st = [s for s in diags if "mostly unknown" in s.message][-1]
        values = {v.key: v.value for v in st.values}
        assert st.level == DiagnosticStatus.WARN and "20.0 %" in st.message
        assert values["map_cells"] == "100 x 80" and values["map_known"] == "20.0 %"
        assert values["map_resolution_m"] == "0.100" and float(values["map_age_s"]) >= 0.0
        # and RViz's picture of it: the known cells only
        wait_for(lambda: clouds.last is not None, 10.0, "the map cloud")
        assert clouds.last.width * clouds.last.height == 20 * 80
        del diags[:]
        pub.publish(elevation_map_to_grid_map(flat_map()))
        wait_for(lambda: any({v.key: v.value for v in s.values}.get("map_known") == "100.0 %"
                             for s in diags), 20.0, "the full map described")
        assert all("mostly unknown" not in s.message for s in diags[-1:])
    finally:
        sub.unregister()
        ros_master.stop_node(proc)
