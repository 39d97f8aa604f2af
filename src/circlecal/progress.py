"""Progress on a terminal: a tqdm bar on stderr, shown only when stderr is a terminal.

Long work reports ``progress(label, fraction)``; :class:`Progress` draws it with tqdm, and is
silent off a terminal (pipes, CI, files) and with ``quiet``.
"""

from __future__ import annotations

import sys


class Progress:
    """A callable ``progress(label, fraction)`` drawing one tqdm bar (0 to 100 %).

    Parameters
    ----------
    quiet : never draw
    stream : where to draw (default stderr); nothing is drawn unless it is a terminal
    """

    def __init__(self, quiet: bool = False, stream=None):
        self.stream = sys.stderr if stream is None else stream
        isatty = getattr(self.stream, "isatty", None)
        self.on = not quiet and bool(isatty and isatty())
        self._bar = None

    def __call__(self, label: str, fraction: float) -> None:
        if not self.on:
            return
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=100, file=self.stream, leave=False, unit="%",
                             bar_format="{l_bar}{bar}| {elapsed}<{remaining}")
        self._bar.set_description_str(label[:40], refresh=False)
        self._bar.n = round(100 * min(max(fraction, 0.0), 1.0))
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
