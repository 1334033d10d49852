"""A calibration run: a fixed sequence of velocity steps sent to one robot while its response is
recorded, for ``cqtd calibrate``.

    python -m cqtd_ros1.calibration_run --robot go1_a --out run.bag [--topic /go1_a/cmd_vel]

Rest, then steps forward and back, left and right, turning both ways (each at a share of the
robot's calibrated limits, with rests between), at 50 Hz on ``--topic``; meanwhile rosbag's
recorder writes the robot's ``cmd_vel``, ``odom/raw``, ``imu/data``, ``pose`` and
``ground_truth`` into ``--out``. About 45 s and 3 m of room in each direction. On a robot, a
person holds the e-stop: the sequence is open loop. It ends with zero commands (also on
Ctrl-C).
"""

import argparse
import os
import subprocess
import sys
import time
from typing import List, Optional, Sequence, Tuple

#: (duration s, share of v_x_max, share of v_y_max, share of omega_max)
SEQUENCE: Sequence[Tuple[float, float, float, float]] = (
    (4.0, 0, 0, 0), (3.0, 0.6, 0, 0), (2.5, 0, 0, 0), (3.0, -0.4, 0, 0), (2.5, 0, 0, 0),
    (3.0, 0, 0.6, 0), (2.5, 0, 0, 0), (3.0, 0, -0.6, 0), (2.5, 0, 0, 0),
    (3.0, 0, 0, 0.8), (2.5, 0, 0, 0), (3.0, 0, 0, -0.8), (4.0, 0, 0, 0))
RECORDED = ("cmd_vel", "odom/raw", "imu/data", "pose", "ground_truth")


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", required=True, help="namespace and calibration file name")
    ap.add_argument("--out", required=True, help="the bag to write")
    ap.add_argument("--topic", default="", help="where the commands go (default /<robot>/cmd_vel)")
    ap.add_argument("--calibration-dir", default="", help="default: the repository's")
    args = ap.parse_args(argv)

    import rospy
    from geometry_msgs.msg import Twist

    from cqtd.calibration import DEFAULT_CALIBRATION_DIR, load_robot_calibration

    cal = load_robot_calibration(os.path.join(args.calibration_dir or DEFAULT_CALIBRATION_DIR,
                                              args.robot + ".yaml"))
    lim = cal.velocity_limits
    ns = "/" + args.robot.strip("/")
    topic = args.topic or ns + "/cmd_vel"
    rospy.init_node("calibration_run", anonymous=True, disable_signals=True)
    pub = rospy.Publisher(topic, Twist, queue_size=10)
    rec = subprocess.Popen(["rosbag", "record", "-O", args.out] + [ns + "/" + t for t in
                                                                    RECORDED],
                           stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                           start_new_session=True)
    deadline = time.time() + 10.0
    while pub.get_num_connections() == 0 and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(1.5)                      # the recorder subscribes
    zero = Twist()
    try:
        for duration, sx, sy, sw in SEQUENCE:
            msg = Twist()
            msg.linear.x, msg.linear.y = sx * lim.v_x_max, sy * lim.v_y_max
            msg.angular.z = sw * lim.omega_max
            end = time.time() + duration
            while time.time() < end and not rospy.is_shutdown():
                pub.publish(msg)
                time.sleep(0.02)
            print("calibration_run: %.1f s at (%.2f, %.2f, %.2f)" % (
                duration, msg.linear.x, msg.linear.y, msg.angular.z), flush=True)
    finally:
        for _ in range(10):
            pub.publish(zero)
            time.sleep(0.02)
        time.sleep(0.5)
        import signal

        os.killpg(rec.pid, signal.SIGINT)
        try:
            rec.wait(15)
        except subprocess.TimeoutExpired:
            os.killpg(rec.pid, signal.SIGKILL)
        rospy.signal_shutdown("calibration run done")
    print("calibration_run: %s (then: cqtd calibrate %s --robot %s)" % (args.out, args.out,
                                                                      args.robot))
    return 0


if __name__ == "__main__":
    sys.exit(main())
