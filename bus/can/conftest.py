"""Fixtures of the CAN tests: the two-link config, and ports (or buses) closed at the end."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from apac.config import RunConfig, load_config

TWO_LINK = Path(__file__).resolve().parents[2] / "configs" / "two_link.toml"


@pytest.fixture
def cfg() -> RunConfig:
    return load_config(TWO_LINK)


@pytest.fixture
def ports() -> Iterator[Callable[[Any], Any]]:
    """Ports (and python-can buses) opened by a test, closed at its end."""
    opened: list[Any] = []

    def add(port: Any) -> Any:
        opened.append(port)
        return port

    yield add
    for p in reversed(opened):
        if isinstance(p, can.BusABC):
            p.shutdown()
        else:
            p.close()
