"""Progress lines for long commands when stderr is not a terminal (issue 9, section 8).

On a terminal the commands draw a bar or a line redrawn in place; in a log
file or a pipe (CI, ``nohup``, ``2> log``) they write plain lines instead, and
a long stage (the reference search of ``rcmdp demo``, drawing the figures, a
slow training iteration) must not leave the log silent. :class:`Heartbeat`
writes every line of a command and, from a daemon thread, adds a line
``<label> <elapsed>s still working: <what>`` whenever nothing was written for
:data:`PROGRESS_EVERY` seconds. See docs/cli.md ("Progress").

Examples
--------
>>> import io, time
>>> s = io.StringIO()
>>> hb = Heartbeat(s, every=0.05, label="demo")  # lines "demo <seconds>s still working: ..."
>>> hb.set("the reference search")
>>> time.sleep(0.3); hb.stop()
>>> "still working: the reference search" in s.getvalue()
True
"""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

__all__ = ["PROGRESS_EVERY", "Heartbeat", "is_terminal"]

#: Longest silence (seconds) on a non-terminal stderr before a "still working" line.
PROGRESS_EVERY = 3.0


def is_terminal(stream: Any) -> bool:
    """``stream.isatty()``, False when the stream has no such method or it fails."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class Heartbeat:
    """Serialises the progress lines of one command and fills silences longer than ``every`` seconds.

    Parameters
    ----------
    stream : text stream
        Where the lines go (``sys.stderr``).
    every : float, default :data:`PROGRESS_EVERY`
        Longest silence in seconds (> 0).
    label : str
        First word of the "still working" lines.
    clock : callable, default ``time.monotonic``
    prefix : callable, optional
        Returns the start of a "still working" line (default
        ``"<label> <elapsed>s"``), so that it matches the command's own lines.

    Notes
    -----
    The thread starts on construction and is a daemon; :meth:`stop` ends it
    (call it in a ``finally``). :meth:`write` may be called from any thread.
    """

    def __init__(self, stream: Any, *, every: float = PROGRESS_EVERY, label: str = "rcmdp",
                 clock: Callable[[], float] = time.monotonic, prefix: Callable[[], str] | None = None) -> None:
        if not isinstance(every, (int, float)) or isinstance(every, bool) or not every > 0:
            raise ValueError(f"`every` must be a positive number of seconds, got {every!r}")
        self.stream, self.every, self.label, self.clock = stream, float(every), str(label), clock
        self.t0 = self.last = clock()
        self.what = "starting"
        self.prefix = prefix if prefix is not None else (lambda: f"{self.label} {self.elapsed():7.1f}s")
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="rcmdp-heartbeat", daemon=True)
        try:
            self._thread.start()
        except RuntimeError:  # no thread may start (a process limit): the run goes on without "still working" lines
            self._stop.set()

    def elapsed(self) -> float:
        """Seconds since construction."""
        return self.clock() - self.t0

    def set(self, what: str) -> None:
        """Name the current activity (used by the next "still working" line)."""
        self.what = str(what)

    def due(self) -> bool:
        """True when at least ``every`` seconds passed since the last line."""
        return self.clock() - self.last >= self.every

    def write(self, line: str) -> None:
        """Write one line (a newline is added) and flush; resets the silence timer."""
        with self._lock:
            try:
                self.stream.write(line + "\n")
                self.stream.flush()
            except (OSError, ValueError):  # a closed or broken stderr must not kill the run
                pass
            self.last = self.clock()

    def _loop(self) -> None:
        while not self._stop.wait(max(0.01, min(self.every, self.every - (self.clock() - self.last)))):
            if self.due():
                self.write(f"{self.prefix()} still working: {self.what}")

    def stop(self) -> None:
        """End the thread (idempotent)."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():  # never started: not alive
            self._thread.join(timeout=2.0)
