"""Progress lines on stderr: redrawn in place on a terminal, whole lines otherwise.

A redrawn line is a run of carriage returns; written to a log file (`> train.log`, a
batch job's output) it reads as one line thousands of updates long. So when the stream
is not a terminal each progress line ends with a newline instead, at most one every
`min_interval_s` seconds (the last one always)."""

from __future__ import annotations

import sys
import time


def is_terminal(stream) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty())


class ProgressLine:
    def __init__(self, stream=None, min_interval_s: float = 0.0, clock=time.monotonic):
        self.stream = sys.stderr if stream is None else stream
        self.terminal = is_terminal(self.stream)
        self.min_interval_s = min_interval_s
        self.clock = clock
        self._last = None      # clock time of the last line a log got
        self._open = False     # a redrawn line awaits its newline

    def show(self, text: str, final: bool = False):
        if self.terminal:
            self.stream.write("\r" + text)
            self._open = True
            if final:
                self.end()
        else:
            now = self.clock()
            if final or self._last is None or now - self._last >= self.min_interval_s:
                self.stream.write(text + "\n")
                self._last = now
        self.stream.flush()

    def end(self):
        """Close a redrawn line so that what follows starts on a line of its own."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False
