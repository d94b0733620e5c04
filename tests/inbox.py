"""A subscription callback that keeps what it receives, for DDS tests to wait on."""

from __future__ import annotations

import threading
import time


class Inbox:
    """Messages of one subscription, collected from the executor thread."""

    def __init__(self):
        self.messages, self.lock = [], threading.Lock()

    def __call__(self, msg):
        with self.lock:
            self.messages.append(msg)

    def wait(self, count, timeout=10.0):
        """The messages once there are `count` of them, or what arrived by the timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if len(self.messages) >= count:
                    return list(self.messages)
            time.sleep(0.02)
        with self.lock:
            return list(self.messages)

    def wait_for(self, predicate, timeout=10.0):
        """The newest message matching `predicate`; AssertionError if none arrives in time."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                for msg in reversed(self.messages):
                    if predicate(msg):
                        return msg
            time.sleep(0.02)
        raise AssertionError("no matching message arrived")
