"""Progress bars for long work: the rate and ETA count from the first finished chunk.

The first chunk of a jitted loop carries JAX's compilation, so a bar timed
from its start shows ETAs of an hour for a run of minutes. `Progress`
says what it is waiting for (``compiling``, a warm-up) in the postfix and
restarts its clock after the first update.
"""

from __future__ import annotations

from tqdm.auto import tqdm


class Progress:
    """A tqdm bar over ``total`` units (blocks, steps).

    Args:
      total, desc, unit, disable, initial: as tqdm's (``initial``: units already done, e.g. resumed).
      waiting: postfix until the first update (default ``"compiling"``).
      warmup: the first ``warmup`` units are a warm-up: the postfix says so until they are done.
      warmup_label: what the warm-up is (``"closed-loop warm-up, unrecorded"``).
    """

    def __init__(self, total: int, desc: str, *, unit: str = "block", disable: bool = False, initial: int = 0,
                 waiting: str = "compiling", warmup: int = 0, warmup_label: str = "warm-up, unrecorded"):
        self.bar = tqdm(total=total, initial=initial, desc=desc, unit=unit, disable=disable)
        self._timed = False
        self._warmup, self._warmup_label = int(warmup), warmup_label
        self.note(waiting)

    def note(self, text: str) -> None:
        """Show ``text`` after the bar (what is going on now), with the warm-up's progress while it lasts."""
        bar = self.bar
        if bar.disable:
            return
        parts = [text] if text else []
        if bar.n < self._warmup:
            parts.append(f"{self._warmup_label}: {bar.n}/{self._warmup} {bar.unit}s")
        bar.set_postfix_str("; ".join(parts), refresh=True)

    def update(self, n: int) -> None:
        """``n`` more units done; the first call restarts the clock (it excludes compilation)."""
        bar = self.bar
        if bar.disable:
            return
        if not self._timed:
            done = bar.n + n
            bar.reset()  # clock, smoothing and last print restart now
            bar.n = bar.initial = bar.last_print_n = done
            self._timed = True
        else:
            bar.update(n)
        self.note("")

    def close(self) -> None:
        self.bar.close()

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
