"""ament_python package goid_curriculum (also a plain pip-installable package)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "goid_curriculum"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["goid_curriculum*", "sim_node*", "learner_node*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
        # The runtime generates goid_interfaces types from these files when rosidl is absent.
        ("share/goid_interfaces/msg", glob("interfaces/msg/*.msg")),
        ("share/goid_interfaces/srv", glob("interfaces/srv/*.srv")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="goid_curriculum developers",
    maintainer_email="dev@goid-curriculum.invalid",
    description="GOID perturbation curriculum for goal-conditioned RL as a ROS 2 node graph",
    license="Apache-2.0",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "curriculum_node = goid_curriculum.curriculum_node:main",
            "sim_node = sim_node.node:main",
            "learner_node = learner_node.node:main",
            "recorder_node = goid_curriculum.bag.recorder_node:main",
            "goid = goid_curriculum.cli.main:main",
        ],
    },
)
