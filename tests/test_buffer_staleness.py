"""bench/buffer_staleness.py on a bag written here with known clouds: its counts are the hand-computed ones."""

from __future__ import annotations

import numpy as np
import pytest
from e2e_helpers import load_script

from goid_curriculum import ros
from goid_curriculum.bag.writer import BagWriter
from goid_curriculum.common.pointcloud import goals_to_cloud
from goid_curriculum.ros.cdr import serialize


@pytest.fixture(scope="module")
def staleness_module():
    return load_script("bench/buffer_staleness.py", "buffer_staleness")


def cloud(goals, **attributes):
    goals = np.asarray(goals, dtype=np.float64)
    return goals_to_cloud(goals, attributes={k: np.asarray(v, dtype=np.float32) for k, v in attributes.items()},
                          frame_id="map", display_z=True)


def stats(iteration: int, inserted: int):
    types = {name: ros.get_type(f"diagnostic_msgs/msg/{name}") for name in ("DiagnosticArray", "DiagnosticStatus",
                                                                            "KeyValue")}
    values = [types["KeyValue"](key="iteration", value=str(iteration)),
              types["KeyValue"](key="goid_buffer/inserted", value=str(inserted))]
    return types["DiagnosticArray"](status=[types["DiagnosticStatus"](hardware_id="point_mass_multipath",
                                                                        values=values)])


def test_counts_of_a_known_bag(tmp_path, staleness_module):
    # Coverage of iteration 0: the policy reaches (0, 0), not (10, 0).
    messages = [
        ("/curriculum/coverage_map", "sensor_msgs/msg/PointCloud2",
         cloud([(0, 0), (10, 0)], success=[1.0, 0.0], iteration=[0, 0])),
        ("/curriculum/goid_buffer", "sensor_msgs/msg/PointCloud2",
         cloud([(0, 0.1), (10, 0.1)], iteration=[0, 0])),
        # Iteration 1 labelled (0, 0.2) and (20, 20) GOID, (3, 3) easy; the buffer took in (6, 5).
        ("/curriculum/labels", "sensor_msgs/msg/PointCloud2",
         cloud([(0, 0.2), (20, 20), (3, 3)], success=[0.5, 0.5, 1.0], label=[1, 1, 0], iteration=[1, 1, 1])),
        ("/curriculum/goid_buffer", "sensor_msgs/msg/PointCloud2",
         cloud([(0, 0.1), (10, 0.1), (6, 5)], iteration=[1, 1, 1])),
        ("/curriculum/stats", "diagnostic_msgs/msg/DiagnosticArray", stats(1, 1)),
    ]
    with BagWriter(tmp_path / "bag") as bag:
        for k, (topic, msgtype, message) in enumerate(messages):
            bag.add_topic(topic, msgtype)
            bag.write(topic, serialize(message), 1_000_000_000 + k)
    rows = staleness_module.staleness(tmp_path / "bag", min_distance=0.3)
    assert rows == [{
        "iteration": 1,
        "buffer_size": 3,
        "buffer_easy_share": pytest.approx(1 / 3),  # (0, 0.1) is easy; (10, 0.1) and (6, 5) lie nearer (10, 0)
        "goid_labels": 2,
        "goid_near_buffer": 1,  # (0, 0.2) is 0.1 m from (0, 0.1); (20, 20) is far from both
        "inserted": 1,
        "coverage_iteration": 0,
    }]
