"""The real-roscore harness itself: master up, a topic round trip through it."""

import rospy
from std_msgs.msg import String

from ros_harness import Recorder, wait_for


def test_master_is_up_and_topics_flow(ros_master):
    import rosgraph
    assert rosgraph.is_master_online(ros_master.uri)
    rec = Recorder("/harness_check", String)
    pub = rospy.Publisher("/harness_check", String, queue_size=1)
    wait_for(lambda: pub.get_num_connections() > 0, 10.0, "subscriber connection")
    pub.publish(String("hello"))
    wait_for(lambda: rec.last is not None, 5.0, "the message")
    assert rec.last.data == "hello"
