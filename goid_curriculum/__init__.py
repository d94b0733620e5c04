"""goid_curriculum: a GOID perturbation curriculum for goal-conditioned RL as a ROS 2 node graph.

Importing the package registers the application's own interface package, ``goid_interfaces``
(``interfaces/`` in a checkout, ``share/goid_interfaces`` once installed), with the runtime and
the bag library, which otherwise know only ROS 2 Jazzy's types.
"""

from pathlib import Path

from goid_curriculum.ros.interface_packages import add_interface_package, find_interface_package

INTERFACES_PACKAGE = "goid_interfaces"

_interfaces = find_interface_package(INTERFACES_PACKAGE, source=Path(__file__).resolve().parents[1] / "interfaces")
if _interfaces is not None:
    add_interface_package(INTERFACES_PACKAGE, _interfaces)
