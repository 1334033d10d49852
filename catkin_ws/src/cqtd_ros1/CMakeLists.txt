cmake_minimum_required(VERSION 3.0.2)
project(cqtd_ros1)

# Python-only package: the nodes (nodes/) adapt the ROS-free core `cqtd` (src/cqtd, installed by pip).
find_package(catkin REQUIRED COMPONENTS rospy)

# Installs the Python package `cqtd_ros1` (setup.py; package_dir src/). The core `cqtd` beside it is
# deliberately not part of it: pyproject.toml at the repository root installs that one.
catkin_python_setup()

# --- Messages and actions (none yet) ------------------------------------------------------------
# When msg/ or action/ files arrive, replace the find_package above and the catkin_package below with:
#   find_package(catkin REQUIRED COMPONENTS rospy message_generation std_msgs geometry_msgs actionlib_msgs)
#   add_message_files(FILES ...)          # msg/*.msg
#   add_action_files(FILES ...)           # action/*.action
#   generate_messages(DEPENDENCIES std_msgs geometry_msgs actionlib_msgs)
#   catkin_package(CATKIN_DEPENDS rospy message_runtime std_msgs geometry_msgs actionlib_msgs)
# On Debian 12 only std_msgs, geometry_msgs and actionlib_msgs ship CMake configs in the packages of
# docker/ros-packages.txt; messages that depend on nav_msgs or sensor_msgs need lib*-msgs-dev as well.

catkin_package(CATKIN_DEPENDS rospy)

# --- Node scripts (none yet) --------------------------------------------------------------------
# catkin_install_python(PROGRAMS nodes/<node>
#   DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})

# --- Tests --------------------------------------------------------------------------------------
if(CATKIN_ENABLE_TESTING)
  # rostests go here (none yet), e.g.:
  #   find_package(rostest REQUIRED)   # on Debian 12 its CMake config comes from librostest-dev
  #   add_rostest(test/<node>.test)
endif()
