"""Shared fixtures. Every DDS test uses ``ros_env``: loopback only, its own domain id."""

from __future__ import annotations

import itertools
import os

import pytest

from goid_curriculum.ros.config import loopback_env

# Domain ids 1..99: 0 (ROS's default) is left to real ROS graphs on the machine, 100 and up to the
# benchmarks (bench/reproduce.py from 120, bench/throughput.py from 200), which may run beside the tests.
_DOMAIN_COUNT = 99
_test_counter = itertools.count()


def next_domain_id() -> int:
    """A domain id for the next test: the test's order number offset by the PID.

    Consecutive tests of one run get consecutive ids; two concurrent runs (different PIDs) start far
    apart, so they collide only if both run ~100 DDS tests at the same moment.
    """
    offset = (os.getpid() * 97) % _DOMAIN_COUNT
    return 1 + (offset + next(_test_counter)) % _DOMAIN_COUNT


def _enter_ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    from goid_curriculum import ros

    ros.shutdown()  # a context left by a test without this fixture would sit in another domain
    for key, value in loopback_env(next_domain_id()).items():
        monkeypatch.setenv(key, value)
    return dict(os.environ)


@pytest.fixture
def ros_env(monkeypatch):
    """Loopback DDS env vars for this test's own domain; set in os.environ and returned for subprocesses.

    The in-process ROS context is shut down after the test, so each test starts a fresh participant.
    """
    from goid_curriculum import ros

    yield _enter_ros_env(monkeypatch)
    ros.shutdown()


@pytest.fixture(scope="module")
def ros_module_env():
    """Like ``ros_env`` for a whole test module (tests sharing one peer process and one domain)."""
    from goid_curriculum import ros

    with pytest.MonkeyPatch.context() as monkeypatch:
        yield _enter_ros_env(monkeypatch)
        ros.shutdown()


# Whole graphs and real node processes: `make test-fast` leaves these modules out (`-m "not e2e"`).
E2E_MODULES = {"test_train", "test_launch", "test_cluster", "test_learning", "test_ros_processes",
               "test_learner_node", "test_record", "test_ros_parameters"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module is not None and item.module.__name__.rpartition(".")[2] in E2E_MODULES:
            item.add_marker(pytest.mark.e2e)
