cmake_minimum_required(VERSION 3.0.2)
project(cqtd_ros1)

# Python-only package: the nodes (nodes/) adapt the ROS-free core `cqtd` (src/cqtd, installed by pip).
find_package(catkin REQUIRED COMPONENTS rospy message_generation std_msgs geometry_msgs actionlib_msgs)

# Installs the Python package `cqtd_ros1` (setup.py; package_dir src/). The core `cqtd` beside it is
# deliberately not part of it: pyproject.toml at the repository root installs that one.
catkin_python_setup()

# --- Messages and actions -----------------------------------------------------------------------
# Only std_msgs, geometry_msgs and actionlib_msgs ship CMake configs on Debian 12 (with the packages
# of docker/ros-packages.txt), so messages here depend on those alone.
add_message_files(FILES TeamState.msg TeamPlan.msg TeamProgress.msg SafetyStatus.msg Heartbeat.msg)
add_action_files(FILES Transport.action)
generate_messages(DEPENDENCIES std_msgs geometry_msgs actionlib_msgs)

catkin_package(CATKIN_DEPENDS rospy message_runtime std_msgs geometry_msgs actionlib_msgs)

# --- Node scripts -------------------------------------------------------------------------------
# Every executable in nodes/; catkin writes a relay into devel/lib/<pkg>/ that runs it with the
# interpreter given to catkin_make (the venv), which is what rosrun and roslaunch start.
# files only: a __pycache__ left by running a node script directly is not a program
file(GLOB NODE_SCRIPTS LIST_DIRECTORIES false ${PROJECT_SOURCE_DIR}/nodes/*)
if(NODE_SCRIPTS)
  catkin_install_python(PROGRAMS ${NODE_SCRIPTS} DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
endif()
install(DIRECTORY launch config rviz DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION} OPTIONAL)

# --- Tests --------------------------------------------------------------------------------------
if(CATKIN_ENABLE_TESTING)
  # rostests go here (none yet), e.g.:
  #   find_package(rostest REQUIRED)   # on Debian 12 its CMake config comes from librostest-dev
  #   add_rostest(test/<node>.test)
endif()
