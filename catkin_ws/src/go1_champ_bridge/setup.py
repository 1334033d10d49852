"""Python setup of the catkin package go1_champ_bridge; run by catkin_python_setup(), not by hand."""
from catkin_pkg.python_setup import generate_distutils_setup
from setuptools import setup

setup(**generate_distutils_setup(packages=["go1_champ_bridge"], package_dir={"": "src"}))
