"""Executors: run the callbacks of their nodes (messages, requests, timers).

- :class:`SingleThreadedExecutor` runs callbacks one at a time in the spinning thread.
- :class:`MultiThreadedExecutor` runs them on a thread pool; callbacks of one node never overlap
  (rclpy's default mutually exclusive group per node), callbacks of different nodes run in
  parallel. A handler of one node that calls another node's service in the same process (the
  curriculum's request_goals calling /sim/evaluate) therefore needs a MultiThreadedExecutor with
  at least as many threads as nodes blocking in such calls; the reply itself never needs an
  executor (clients complete on the receive thread).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from goid_curriculum.ros.context import Context, get_context
from goid_curriculum.ros.futures import Future


class Executor:
    """Common node bookkeeping and waiting; subclasses decide where callbacks run."""

    def __init__(self, *, context: Context | None = None):
        self.context = context or get_context()
        self._nodes: list[Any] = []
        self._rotation = 0
        self._stopped = False
        self._serving_after_shutdown = False  # spin_after_shutdown: a shutdown request does not stop us

    def add_node(self, node: Any) -> bool:
        """Spin this node too; False if it was already added."""
        with self.context.work_available:
            if node in self._nodes:
                return False
            self._nodes.append(node)
            self.context.work_available.notify_all()
            return True

    def remove_node(self, node: Any) -> None:
        """Stop spinning a node."""
        with self.context.work_available:
            if node in self._nodes:
                self._nodes.remove(node)

    def get_nodes(self) -> list[Any]:
        """The nodes this executor spins."""
        return list(self._nodes)

    def _busy(self, node: Any) -> bool:
        return False

    def _can_start(self) -> bool:
        return True

    def _wait_for_work(self, timeout_sec: float | None, until: Callable[[], bool] | None = None):
        """The next ``(node, callable)`` to run, or None on timeout, shutdown or ``until()``."""
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        condition = self.context.work_available
        with condition:
            while True:
                shutting_down = self.context.shutdown_requested and not self._serving_after_shutdown
                if shutting_down or self._stopped or (until is not None and until()):
                    return None
                self._nodes = [node for node in self._nodes if not node._destroyed]
                now = time.monotonic()
                next_due = float("inf")
                if self._can_start():
                    count = len(self._nodes)
                    for offset in range(count):
                        node = self._nodes[(self._rotation + offset) % count]
                        if self._busy(node):
                            continue
                        work = node._take_work(now)
                        if work is not None:
                            self._rotation = (self._rotation + offset + 1) % max(count, 1)
                            return node, work
                        next_due = min(next_due, node._next_timer_due())
                wake = next_due if deadline is None else min(next_due, deadline)
                if deadline is not None and now >= deadline:
                    return None
                condition.wait(None if wake == float("inf") else max(wake - now, 0.0))

    def spin_once(self, timeout_sec: float | None = None) -> bool:
        """Run at most one callback, waiting up to ``timeout_sec``; True if one ran."""
        raise NotImplementedError

    def spin(self) -> None:
        """Run callbacks until shutdown (SIGINT/SIGTERM, ``ros.shutdown()``) or ``executor.shutdown()``."""
        while not self.context.shutdown_requested and not self._stopped:
            self.spin_once(timeout_sec=None)

    def spin_until_future_complete(self, future: Future, timeout_sec: float | None = None) -> None:
        """Run callbacks until ``future`` is done or ``timeout_sec`` passed."""
        future.add_done_callback(lambda _f: self._wake())
        deadline = None if timeout_sec is None else time.monotonic() + timeout_sec
        while not future.done() and not self.context.shutdown_requested:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return
            self._spin_once_until(remaining, future.done)

    def _spin_once_until(self, timeout_sec: float | None, until: Callable[[], bool]) -> bool:
        return self.spin_once(timeout_sec)

    def _wake(self) -> None:
        with self.context.work_available:
            self.context.work_available.notify_all()

    def spin_after_shutdown(self, timeout_sec: float, until: Callable[[], bool] | None = None) -> None:
        """Go on running callbacks although shutdown was requested, for ``timeout_sec`` or until ``until()``.

        For a node that others still need while they stop: the curriculum answers the learner's last
        checkpoint request after a Ctrl-C that reached both. ``until`` is polled every 20 ms.
        """
        deadline = time.monotonic() + timeout_sec
        self._serving_after_shutdown = True
        try:
            while not self._stopped and not (until is not None and until()):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                self._spin_once_until(min(remaining, _AFTER_SHUTDOWN_POLL_S), until)
        finally:
            self._serving_after_shutdown = False

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop spinning."""
        self._stopped = True
        self._wake()
        return True


class SingleThreadedExecutor(Executor):
    """Runs callbacks in the thread that spins, one at a time; a callback's exception propagates."""

    def spin_once(self, timeout_sec: float | None = None) -> bool:
        """Run at most one callback."""
        return self._spin_once_until(timeout_sec, None)

    def _spin_once_until(self, timeout_sec: float | None, until: Callable[[], bool] | None) -> bool:
        item = self._wait_for_work(timeout_sec, until)
        if item is None:
            return False
        _node, work = item
        work()
        return True


class MultiThreadedExecutor(Executor):
    """Runs callbacks on ``num_threads`` threads; one node's callbacks never overlap."""

    def __init__(self, num_threads: int | None = None, *, context: Context | None = None):
        super().__init__(context=context)
        self.num_threads = num_threads or max(4, os.cpu_count() or 1)
        self._pool = ThreadPoolExecutor(self.num_threads, thread_name_prefix="ros-executor")
        self._running: set[int] = set()
        self._in_flight = 0
        self._errors: list[BaseException] = []

    def _busy(self, node: Any) -> bool:
        return id(node) in self._running

    def _can_start(self) -> bool:
        return self._in_flight < self.num_threads

    def spin_once(self, timeout_sec: float | None = None) -> bool:
        """Start at most one callback on the pool; re-raises the first exception a callback raised."""
        return self._spin_once_until(timeout_sec, None)

    def _spin_once_until(self, timeout_sec: float | None, until: Callable[[], bool] | None) -> bool:
        self._raise_errors()
        item = self._wait_for_work(timeout_sec, until)
        if item is None:
            return False
        node, work = item
        with self.context.work_available:
            self._running.add(id(node))
            self._in_flight += 1
        self._pool.submit(self._run, node, work)
        return True

    def _run(self, node: Any, work: Callable[[], None]) -> None:
        try:
            work()
        except BaseException as error:  # noqa: BLE001 - handed to the spinning thread
            node.get_logger().error(f"callback raised {type(error).__name__}: {error}")
            self._errors.append(error)
        finally:
            with self.context.work_available:
                self._running.discard(id(node))
                self._in_flight -= 1
                self.context.work_available.notify_all()

    def _raise_errors(self) -> None:
        if self._errors:
            error = self._errors.pop(0)
            raise error

    def spin(self) -> None:
        """Run callbacks until shutdown; re-raises a callback's exception."""
        try:
            super().spin()
        finally:
            self._raise_errors()

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        """Stop spinning and let running callbacks finish in the background."""
        super().shutdown(timeout_sec)
        self._pool.shutdown(wait=False)
        return True


_AFTER_SHUTDOWN_POLL_S = 0.02
_default_executors: dict[int, SingleThreadedExecutor] = {}
_default_lock = threading.Lock()


def get_global_executor() -> SingleThreadedExecutor:
    """The context's default single-threaded executor (used by ``spin`` / ``spin_once``)."""
    context = get_context()
    with _default_lock:
        executor = _default_executors.get(id(context))
        if executor is None or executor.context is not context:
            executor = _default_executors[id(context)] = SingleThreadedExecutor(context=context)
        return executor


@contextlib.contextmanager
def _spinning(node: Any, executor: Executor | None) -> Iterator[Executor]:
    """The executor to use (the global one by default) with `node` added for the block, then removed."""
    executor = executor or get_global_executor()
    added = executor.add_node(node)
    try:
        yield executor
    finally:
        if added:
            executor.remove_node(node)


def spin(node: Any, executor: Executor | None = None) -> None:
    """Spin one node until shutdown (SIGINT/SIGTERM make it return)."""
    with _spinning(node, executor) as running:
        running.spin()


def spin_after_shutdown(node: Any, timeout_sec: float, until: Callable[[], bool] | None = None,
                        executor: Executor | None = None) -> None:
    """Run ``node``'s callbacks after a shutdown request for ``timeout_sec`` or until ``until()`` is true."""
    with _spinning(node, executor) as running:
        running.spin_after_shutdown(timeout_sec, until)


def spin_once(node: Any, *, executor: Executor | None = None, timeout_sec: float | None = None) -> bool:
    """Run at most one callback of ``node``; True if one ran."""
    with _spinning(node, executor) as running:
        return running.spin_once(timeout_sec=timeout_sec)


def spin_until_future_complete(
    node: Any, future: Future, executor: Executor | None = None, timeout_sec: float | None = None
) -> None:
    """Spin ``node`` until ``future`` is done or ``timeout_sec`` passed."""
    with _spinning(node, executor) as running:
        running.spin_until_future_complete(future, timeout_sec)
