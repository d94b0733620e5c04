"""A thread-safe future for service calls (rclpy's ``Future`` with a blocking ``result``)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any


class ServiceTimeout(TimeoutError):
    """A service call that got no reply in time (or found no server)."""


class Future:
    """The eventual result of an asynchronous call; done callbacks run on the completing thread."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._result: Any = None
        self._exception: BaseException | None = None
        self._cancelled = False
        self._callbacks: list[Callable[[Future], None]] = []
        self.timeout_message = "the future did not complete in time"

    def done(self) -> bool:
        """True once a result, an exception or a cancellation is set."""
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        """Block until done or `timeout` seconds pass; True if done (not in rclpy: waits without polling)."""
        return self._event.wait(timeout)

    def cancelled(self) -> bool:
        """True if cancelled before completing."""
        return self._cancelled

    def result(self, timeout: float | None = None) -> Any:
        """Wait up to ``timeout`` seconds (forever if None) and return the result.

        Raises the call's exception, or :class:`ServiceTimeout` if it is still pending.
        """
        if not self._event.wait(timeout):
            raise ServiceTimeout(f"{self.timeout_message} (waited {timeout} s)")
        if self._cancelled:
            raise ServiceTimeout(f"{self.timeout_message} (cancelled)")
        if self._exception is not None:
            raise self._exception
        return self._result

    def exception(self) -> BaseException | None:
        """The exception the call ended with, if any (non-blocking)."""
        return self._exception

    def set_result(self, result: Any) -> None:
        """Complete with a result (first completion wins)."""
        self._complete(result=result)

    def set_exception(self, exception: BaseException) -> None:
        """Complete with an exception."""
        self._complete(exception=exception)

    def cancel(self) -> None:
        """Cancel a pending future."""
        self._complete(cancelled=True)

    def _complete(self, result: Any = None, exception: BaseException | None = None, cancelled: bool = False):
        with self._lock:
            if self._event.is_set():
                return
            self._result, self._exception, self._cancelled = result, exception, cancelled
            self._event.set()
            callbacks, self._callbacks = self._callbacks, []
        for callback in callbacks:
            callback(self)

    def add_done_callback(self, callback: Callable[[Future], None]) -> None:
        """Call ``callback(future)`` when done (right away if it already is)."""
        with self._lock:
            if not self._event.is_set():
                self._callbacks.append(callback)
                return
        callback(self)
