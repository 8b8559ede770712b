"""Progress lines: redrawn on a terminal, whole (and throttled) lines in a log."""

import io

from telegate_jax import console


class Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_terminal_gets_one_line_redrawn_in_place_and_closed_once():
    out = Terminal()
    line = console.ProgressLine(out)
    line.show("update 1")
    line.show("update 2")
    line.end()
    line.end()  # nothing left open: no second newline
    assert out.getvalue() == "\rupdate 1\rupdate 2\n"


def test_a_log_gets_whole_lines_at_most_one_per_interval_and_always_the_last():
    now = [0.0]
    out = io.StringIO()  # a file or a pipe: not a terminal
    line = console.ProgressLine(out, min_interval_s=5.0, clock=lambda: now[0])
    for t, text in [(0.0, "a"), (2.0, "b"), (5.5, "c"), (6.0, "d")]:
        now[0] = t
        line.show(text)
    now[0] = 6.5
    line.show("done", final=True)
    line.end()
    assert out.getvalue() == "a\nc\ndone\n"


def test_a_stream_without_isatty_counts_as_a_log():
    class Bare:
        def __init__(self):
            self.text = ""

        def write(self, s):
            self.text += s

        def flush(self):
            pass

    out = Bare()
    console.ProgressLine(out).show("x")
    assert out.text == "x\n"
