"""The background queue that writes run logs off the request path, bounded
(back-pressure when full) and drained on shutdown."""
from __future__ import annotations

import queue
import threading
import time
from typing import Any, Callable

# mcap_ros2's own Writer has no channel metadata, which rosbag2 readers need; its CDR
# encoder is the piece we reuse (rclpy's serializer pads some messages, which the
# pure-Python readers then reject).


class LogQueue:
    """Finishes run logs in one background thread, in the order they were submitted.

    A job is a callable that writes and closes one run log.  ``submit`` blocks while
    ``maxsize`` jobs are waiting, so a slow disk slows the caller down instead of
    letting memory grow (back-pressure).  A job may wait for a ``gate`` event (the
    node sets it once the service response is sent, so that the response is not
    delayed by the log being written).  :meth:`drain` waits until every submitted
    job is done (the node calls it before it exits on SIGINT).  Failures are kept for
    :meth:`take_failures` and passed to ``on_error``; the thread never dies of one.
    """

    #: Longest wait for a gate; a response that is never sent does not hold logs back.
    GATE_TIMEOUT = 0.5

    def __init__(self, maxsize: int = 32, on_error: Callable[[str], None] | None = None):
        self.maxsize = int(maxsize)
        self._jobs: queue.Queue = queue.Queue(self.maxsize)
        self._on_error = on_error
        self._failures: list[str] = []
        self._failures_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="vi_planner_log", daemon=True)
        self._thread.start()

    def submit(self, job: Callable[[], Any], gate: threading.Event | None = None) -> None:
        """Queue one job; blocks while the queue is full."""
        self._jobs.put((job, gate))

    def pending(self) -> int:
        """Jobs submitted and not finished yet."""
        return self._jobs.unfinished_tasks

    def _run(self) -> None:
        while True:
            item = self._jobs.get()
            try:
                if item is None:
                    return
                job, gate = item
                if gate is not None:
                    gate.wait(self.GATE_TIMEOUT)
                job()
            except Exception as exc:  # noqa: BLE001 - one bad log must not stop the others
                self._fail(str(exc) or type(exc).__name__)
            finally:
                self._jobs.task_done()

    def _fail(self, reason: str) -> None:
        with self._failures_lock:
            self._failures.append(reason)
        if self._on_error is not None:
            try:
                self._on_error(reason)
            except Exception:  # noqa: BLE001
                pass

    def take_failures(self) -> list[str]:
        """The failures since the last call, oldest first."""
        with self._failures_lock:
            out, self._failures = self._failures, []
        return out

    def drain(self, timeout: float | None = None) -> bool:
        """Wait until every submitted job is done; False if ``timeout`` passed first."""
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._jobs.all_tasks_done:
            while self._jobs.unfinished_tasks:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._jobs.all_tasks_done.wait(remaining)
        return True

    def close(self, timeout: float | None = None) -> bool:
        """Drain, then stop the thread; False if the jobs did not finish in time."""
        done = self.drain(timeout)
        if done:
            self._jobs.put(None)
            self._thread.join(timeout)
        return done
