"""trial_logger_node's parameters (ROS-free): where a field trial is logged and what is recorded.

The node (cqtd_ros1/nodes/trial_logger_node) parses its private params into
``TrialLoggerConfig`` at start-up (``cqtd_ros1.params.load_config``): an unknown key or a value
out of range stops it with the key's name, like every other node's.
"""

from typing import List, Optional

from pydantic import Field

from cqtd.config import StrictModel

#: The team's and the simulator's topics recorded by default.
DEFAULT_TOPICS = (
    "/team/plan", "/team/progress", "/team/state", "/team/safety", "/team/markers",
    "/team/team_markers",
    "/team/transport/goal", "/team/transport/result", "/team/transport/feedback",
    "/team/teleop/cmd_vel", "/sim/mount_distance", "/diagnostics", "/tf", "/tf_static",
    "/rosout",
)
#: Each robot's topics recorded by default (relative to its namespace).
ROBOT_TOPICS = ("cmd_vel", "cmd_vel/mux", "cmd_vel/auto", "cmd_vel/teleop", "mux/active",
                "odom/raw", "imu/data", "pose", "odometry/filtered", "champ_ok",
                "tracker/error", "ground_truth")
#: KiB, the recorder's chunk: what a recorder killed outright (not its logger) may lose.
DEFAULT_CHUNK_KB = 256


class TrialLoggerConfig(StrictModel):
    """Private params of ``trial_logger_node`` (team.launch sets log_dir, trial_id and
    calibration_dir)."""

    log_dir: str = Field("~/cqtd_trials", min_length=1,
                         description="folder for the trial's bags and <trial_id>.json")
    trial_id: str = Field("", description='file stem; "" = "trial_<UTC time>"')
    robots: List[str] = Field(["go1_a", "go1_b"], min_length=1,
                              description="robot namespaces whose topics are recorded")
    topics: Optional[List[str]] = Field(
        None, min_length=1, description="topics to record; unset = the team's topics and each "
                                        "robot's (cqtd.io.trial_logger)")
    calibration_dir: str = Field("", description="folder whose calibration files the trial's "
                                                 'metadata keeps; "" = the repository\'s')
    chunk_kb: int = Field(DEFAULT_CHUNK_KB, ge=1, le=65536,
                          description="KiB, the recorder's chunk: at most what is lost when the "
                                      "recorder itself (not this node) is killed or the laptop "
                                      "loses power; rosbag's default 768")

    def topic_list(self) -> List[str]:
        """The topics to record: ``topics``, or the default team and robot topics."""
        if self.topics is not None:
            return list(self.topics)
        return list(DEFAULT_TOPICS) + ["/%s/%s" % (r.strip("/"), t) for r in self.robots
                                       for t in ROBOT_TOPICS]
