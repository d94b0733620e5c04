"""CPU cores and torch threads, shared by the sims (MuJoCo's pools) and the learner (torch); CPU steal."""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator
from pathlib import Path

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
    import torch  # here, so the shard processes (which need only available_cores) start without torch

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


def cpu_ticks(stat_text: str | None = None) -> list[int] | None:
    """/proc/stat's first line: user, nice, system, idle, iowait, irq, softirq, steal ticks (None: none)."""
    if stat_text is None:
        try:
            stat_text = Path("/proc/stat").read_text()
        except OSError:
            return None
    fields = stat_text.split("\n", 1)[0].split()
    if len(fields) < 9 or fields[0] != "cpu":
        return None
    return [int(value) for value in fields[1:9]]


def cpu_times(stat_text: str | None = None) -> tuple[int, int] | None:
    """(all, steal) CPU time in clock ticks from /proc/stat's first line; None where there is none.

    Steal is time the hypervisor gave this machine's vCPUs to someone else: on a shared host it
    stretches wall-clock without any change in the code.
    """
    ticks = cpu_ticks(stat_text)
    return None if ticks is None else (sum(ticks), ticks[7])


def cpu_idle_times(stat_text: str | None = None) -> tuple[int, int] | None:
    """(all, idle + iowait) CPU time in clock ticks from /proc/stat's first line; None where there is none."""
    ticks = cpu_ticks(stat_text)
    return None if ticks is None else (sum(ticks), ticks[3] + ticks[4])


def tick_share(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of all CPU ticks between two (all, part) readings that were the part's."""
    if before is None or after is None or after[0] <= before[0]:
        return None
    return (after[1] - before[1]) / (after[0] - before[0])


def steal_share(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """The share of CPU time stolen by the hypervisor between two cpu_times() readings."""
    return tick_share(before, after)
