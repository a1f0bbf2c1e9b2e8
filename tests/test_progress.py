"""Progress display: rate and time left on a terminal, silent otherwise or with quiet."""

from __future__ import annotations

import io

from vdusd.progress import Progress


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_on_a_terminal_shows_rate_and_time_left() -> None:
    out = _Tty()
    with Progress(3, "bake", stream=out) as p:
        for i in range(3):
            p.update(i + 1)
    text = out.getvalue()
    assert "bake: 3/3 frames" in text and "/s" in text and "s left" in text
    assert text.endswith("\n")


def test_progress_silent_when_not_a_tty_or_quiet() -> None:
    plain = io.StringIO()
    with Progress(5, "render", stream=plain) as p:
        p.update(5)
    assert plain.getvalue() == ""
    tty = _Tty()
    with Progress(5, "render", stream=tty, quiet=True) as p:
        p.update(5)
    assert tty.getvalue() == ""
