"""The progress bar of every stage's CLI: simulated seconds on stderr, with the elapsed
and the remaining wall time (tqdm's ETA), refreshed at most twice a second."""

from __future__ import annotations

import sys
from typing import Any


def progress_bar(total: float, desc: str, *, initial: float = 0.0, show: bool = True,
                 time_format: str = ".4g") -> Any:
    """A tqdm bar over simulated time ``[initial, total]`` s, labelled ``desc``, drawn on
    stderr when ``show``; ``bar.update(dt)`` or ``bar.n = t; bar.refresh()`` advance it,
    ``bar.set_postfix_str`` adds e.g. the step count."""
    from tqdm import tqdm

    fmt = ("{desc}: {percentage:3.0f}%|{bar}| t={n:" + time_format + "}/{total:"
           + time_format + "} s [{elapsed}<{remaining}{postfix}]")
    return tqdm(total=total, initial=initial, desc=desc, unit="s", file=sys.stderr,
                disable=not show, mininterval=0.5, dynamic_ncols=True, bar_format=fmt)
