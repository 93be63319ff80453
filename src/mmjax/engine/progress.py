"""Progress of a long run: a bar on a terminal, a one-line log report every few seconds elsewhere.

On a terminal (stderr a tty) or in a Jupyter kernel (the cell shows it) it is a
tqdm bar. Elsewhere (a Slurm log, a pipe) it logs ``<desc>: done/total <unit>s,
<rate>, ETA`` to the ``mmjax`` logger at most every `every` seconds, and once at
the end.
"""

from __future__ import annotations

import datetime
import logging
import sys
import time

log = logging.getLogger("mmjax")


def interactive() -> bool:
    """Whether someone watches stderr: a terminal, or a Jupyter kernel's cell output."""
    if sys.stderr.isatty():
        return True
    ipython = sys.modules.get("IPython")  # only if the user's session imported it
    shell = ipython.get_ipython() if ipython is not None and hasattr(ipython, "get_ipython") else None
    return type(shell).__name__ == "ZMQInteractiveShell"


def _clock(seconds: float) -> str:
    return str(datetime.timedelta(seconds=round(max(seconds, 0.0))))


class ProgressReport:
    """Progress over `total` units (samples, points, steps); `update(n)` after each piece of work."""

    def __init__(
        self,
        desc: str,
        total: float,
        unit: str,
        initial: float = 0.0,
        enabled: bool | None = None,
        every: float = 5.0,
        rate_unit: str = "",
        rate_per_unit: float = 0.0,
    ):
        self.desc, self.total, self.unit, self.done, self.every = desc, total, unit, initial, every
        self.rate_unit, self.rate_per_unit = rate_unit, rate_per_unit
        self.start_done, self.t0, self.last = initial, time.perf_counter(), time.perf_counter()
        tty = interactive()
        self.bar = None
        self.logging = (not tty) if enabled is None else (enabled and not tty)
        if (tty if enabled is None else enabled) and tty:
            from tqdm import tqdm

            fmt = "{l_bar}{bar}| {n:.1f}/{total:.0f} " + unit + "s [{elapsed}<{remaining}]{postfix}"
            self.bar = tqdm(total=total, initial=initial, desc=desc, unit=unit, bar_format=fmt)

    def text(self) -> str:
        """``desc: done/total units (pct), rate, ETA`` of the work so far."""
        elapsed = time.perf_counter() - self.t0
        new = self.done - self.start_done
        rate = new / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        pct = 100 * self.done / self.total if self.total else 100.0
        speed = f", {rate * self.rate_per_unit:.3g} {self.rate_unit}" if self.rate_unit and rate else ""
        left = f", ETA {_clock(eta)}" if eta == eta and self.done < self.total else ""
        done = f"{self.done:g}/{self.total:g} {self.unit}s ({pct:.0f} %)"
        return f"{self.desc}: {done}{speed}, {_clock(elapsed)} so far{left}"

    def update(self, n: float, postfix: str = "") -> None:
        self.done += n
        if self.bar is not None:
            if postfix:
                self.bar.set_postfix_str(postfix)
            self.bar.update(n)
        elif self.logging and time.perf_counter() - self.last >= self.every:
            self.last = time.perf_counter()
            log.info(self.text())

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        elif self.logging and self.done > self.start_done:
            log.info(self.text())
