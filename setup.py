"""ament_python package goid_curriculum (also a plain pip-installable package).

Name, version, dependencies and console scripts are in pyproject.toml; this file adds what colcon
and ROS 2 need beside them: the ament index marker, package.xml, config, launch files and the
goid_interfaces definitions under share/.
"""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "goid_curriculum"

setup(
    packages=find_packages(include=["goid_curriculum*", "sim_node*", "learner_node*", "policy_node*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml") + glob("config/*.rviz") + glob("config/*.json")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        # The runtime generates goid_interfaces types from these files when rosidl is absent.
        ("share/goid_interfaces/msg", glob("interfaces/msg/*.msg")),
        ("share/goid_interfaces/srv", glob("interfaces/srv/*.srv")),
        ("share/goid_interfaces/action", glob("interfaces/action/*.action")),
    ],
    # Here, not as requires-python in pyproject.toml: setuptools turns that into an object colcon
    # cannot read back from its `setup.py` introspection (ast.literal_eval), and the build fails.
    python_requires=">=3.10",
    zip_safe=False,
)
