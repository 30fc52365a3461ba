"""The progress bar of a run."""

from __future__ import annotations

import sys
from typing import Any


class Progress:
    """A tqdm bar on stderr that appears only if the run lasts more than two seconds."""

    def __init__(self, total: int, desc: str, enabled: bool = True, every: int = 500) -> None:
        self.every = every
        self._bar: Any = None
        if enabled:
            try:
                from tqdm import tqdm

                self._bar = tqdm(total=total, desc=desc, unit="cyc", delay=2.0,
                                 file=sys.stderr, mininterval=0.5, leave=False)
            except ImportError:  # pragma: no cover
                self._bar = None

    def update(self, n: int) -> None:
        if self._bar is not None:
            self._bar.update(n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
