"""Python setup of the catkin package cqtd_ros1; run by catkin_python_setup(), not by hand."""
from catkin_pkg.python_setup import generate_distutils_setup
from setuptools import setup

setup(**generate_distutils_setup(packages=["cqtd_ros1"], package_dir={"": "src"}))
