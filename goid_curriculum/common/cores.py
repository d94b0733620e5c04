"""CPU cores and torch threads, shared by the sims (MuJoCo's pools) and the learner (torch)."""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator

import torch

# torch's thread count is per process: blocks running at once in one process (`goid train`) share
# one saved value, restored when the last of them finishes.
_torch_threads_lock = threading.Lock()
_torch_threads_users = 0
_torch_threads_saved = 0


def available_cores() -> int:
    """Every core this process may use (its CPU affinity where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """Run the block with `count` torch threads (a second thread only slows small batches down)."""
    global _torch_threads_users, _torch_threads_saved
    with _torch_threads_lock:
        if _torch_threads_users == 0:
            _torch_threads_saved = torch.get_num_threads()
            torch.set_num_threads(count)
        _torch_threads_users += 1
    try:
        yield
    finally:
        with _torch_threads_lock:
            _torch_threads_users -= 1
            if _torch_threads_users == 0:
                torch.set_num_threads(_torch_threads_saved)
