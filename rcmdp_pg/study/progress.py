"""Progress reporting of the study and the sweep (a tqdm bar on a terminal, plain lines otherwise)."""

from __future__ import annotations

import sys
import time
from typing import Any

import numpy as np

__all__: list[str] = []


class _Progress:
    """tqdm bar on a terminal, plain lines otherwise; silent when disabled.

    In the plain-lines mode (stderr not a terminal) every finished stage is a
    line ``[k/total] <seconds>s <what was done>``, the notes of a running
    stage (training iterations, the reference bracket) are lines
    ``[k/total] <seconds>s ... <note>`` at most every
    :data:`rcmdp_lp._cli_progress.PROGRESS_EVERY` seconds, and a
    :class:`rcmdp_lp._cli_progress.Heartbeat` adds ``still working: <stage>``
    whenever a stage is silent that long (e.g. drawing the figures).
    """

    def __init__(self, total: int, mode: Any, desc: str, every: float | None = None):
        from rcmdp_lp._cli_progress import PROGRESS_EVERY, Heartbeat, is_terminal

        self.bar = None
        self.beat = None
        self.done = 0
        self.total = total
        self.t0 = time.perf_counter()
        self.stream = sys.stderr
        self.current = ""
        self.emit = mode if callable(mode) and not isinstance(mode, (bool, np.bool_)) else None
        if self.emit is not None:
            self.mode = "callback"
        elif mode is False:
            self.mode = "off"
        else:  # None / True: a bar on a terminal, plain lines otherwise
            self.mode = "bar" if is_terminal(self.stream) else "lines"
        if self.mode == "bar":
            try:
                import shutil

                from tqdm import tqdm

                # a pty of size 0 x 0 (e.g. under `script`) would make tqdm hide the bar: fall back to 100 x 24
                cols, rows = shutil.get_terminal_size((100, 24))
                self.bar = tqdm(total=total, desc=desc, unit="step", leave=True, file=self.stream,
                                ncols=cols if cols >= 40 else 100, nrows=rows if rows >= 2 else 24,
                                mininterval=0.2)
            except ImportError:  # pragma: no cover - tqdm is a dependency
                self.mode = "lines"
        if self.mode == "lines":
            self.beat = Heartbeat(self.stream, every=PROGRESS_EVERY if every is None else every, label=desc,
                                  prefix=self._prefix)

    def _prefix(self) -> str:
        return f"[{self.done}/{self.total}] {time.perf_counter() - self.t0:7.1f}s"

    def begin(self, text: str) -> None:
        """Name the stage now running (the heartbeat's ``still working: <text>``)."""
        self.current = text
        if self.beat is not None:
            self.beat.set(f"{text} (step {self.done + 1}/{self.total})")

    def note(self, text: str) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=True)
        elif self.beat is not None:
            self.beat.set(text)
            if self.beat.due():
                self.beat.write(f"{self._prefix()} ... {text}")

    def step(self, text: str) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.set_postfix_str(text, refresh=False)
            self.bar.update(1)
        elif self.emit is not None:
            self.emit(f"[{self.done}/{self.total}] {text}")
        elif self.beat is not None:
            self.beat.write(f"{self._prefix()} {text}")
            self.beat.set(f"step {self.done + 1}/{self.total}" if self.done < self.total else "finishing")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        if self.beat is not None:
            self.beat.stop()
