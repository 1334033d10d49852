cmake_minimum_required(VERSION 3.0.2)
project(go1_champ_bridge)

# Python-only package: per-robot bridge between the CQTD team nodes and CHAMP on a Go1.
find_package(catkin REQUIRED COMPONENTS rospy)

# Installs the Python package `go1_champ_bridge` (setup.py; package_dir src/).
catkin_python_setup()

catkin_package(CATKIN_DEPENDS rospy)

# --- Node scripts -------------------------------------------------------------------------------
# Every executable in nodes/; catkin writes a relay into devel/lib/<pkg>/ that runs it with the
# interpreter given to catkin_make (the venv), which is what rosrun and roslaunch start.
# files only: a __pycache__ left by running a node script directly is not a program
file(GLOB NODE_SCRIPTS LIST_DIRECTORIES false ${PROJECT_SOURCE_DIR}/nodes/*)
if(NODE_SCRIPTS)
  catkin_install_python(PROGRAMS ${NODE_SCRIPTS} DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION})
endif()
install(DIRECTORY launch config DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION} OPTIONAL)

# --- Tests --------------------------------------------------------------------------------------
if(CATKIN_ENABLE_TESTING)
  # rostests go here (none yet), e.g.:
  #   find_package(rostest REQUIRED)   # on Debian 12 its CMake config comes from librostest-dev
  #   add_rostest(test/<node>.test)
endif()
