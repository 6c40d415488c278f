"""The live loop's calls that may hang: ``capture`` and ``move_to``, each on a worker
thread of its own, with a timeout."""

from __future__ import annotations

import queue
import threading

__all__ = ["Worker"]


class Worker:
    """Calls ``fn`` on one worker thread of its own, with a timeout.

    One thread for the whole session, because camera drivers, robot connections and OpenGL
    contexts belong to the thread that opened them; a daemon thread, so a call that never
    returns cannot keep the process alive. A call that times out raises ``TimeoutError``
    and keeps the thread busy: the next call first waits (up to the timeout) for it to
    finish, so two calls never run at once, and raises ``busy(message)`` if it does not."""

    def __init__(self, fn, timeout_s, name: str, busy=TimeoutError):
        self.fn, self.timeout_s, self.name, self.busy = fn, timeout_s, name, busy
        self._jobs: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._busy: threading.Event | None = None

    def _work(self):
        while (job := self._jobs.get()) is not None:
            done, box, args = job
            try:
                box["value"] = self.fn(*args)
            except BaseException as e:  # noqa: BLE001 - re-raised on the caller's thread
                box["error"] = e
            done.set()

    def __call__(self, *args):
        if not self.timeout_s:
            return self.fn(*args)
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name=self.name, daemon=True)
            self._thread.start()
        if self._busy is not None:
            if not self._busy.wait(self.timeout_s):
                raise self.busy(
                    f"{self.name} is still busy with a call that timed out "
                    f"({self.timeout_s} s, then {self.timeout_s} s more)"
                )
            self._busy = None
        done, box = threading.Event(), {}
        self._jobs.put((done, box, args))
        if not done.wait(self.timeout_s):
            self._busy = done
            raise TimeoutError(f"{self.name}: no reply within {self.timeout_s} s")
        if "error" in box:
            raise box["error"]
        return box["value"]

    def close(self):
        if self._thread is not None:
            self._jobs.put(None)
