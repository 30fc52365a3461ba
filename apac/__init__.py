"""APAC-bus: decentralized adaptive joint control (APAC) of a simulated robot, one process per
joint agent, over Zenoh or CAN, or in one process.

The Python API (``docs/api.md``)::

    import apac

    cfg = apac.load_config("configs/two_link.toml", duration=2.0, transport="inproc")
    result = apac.run(cfg, out="runs/mine")
    result.outcome, result.metrics.rms_error_deg, result.telemetry()["joint1"].error

``load_config``, ``run``, ``compare``, ``campaign``, ``start`` (a distributed run with
outside joints, ``apac/start.py``), their results (``RunResult``,
``Metrics``, ``Telemetry``, ``Comparison``, ``CampaignResult``) and errors (``ConfigError``,
``InputError``, ``RunError``, ``ApacError``) are loaded on first use: ``import apac`` stays
light (no Pinocchio, no Numba until a run needs them).
"""

from __future__ import annotations

import sys
import types
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from contract.errors import ApacError, InputError, RunError

    from .api import (
        CampaignResult,
        Comparison,
        Config,
        ConfigError,
        JointSeries,
        Metrics,
        RunResult,
        Telemetry,
        campaign,
        compare,
        load_config,
        run,
    )
    from .start import start

__all__ = ["CampaignResult", "Comparison", "Config", "ConfigError", "JointSeries", "Metrics",
           "RunResult", "Telemetry", "campaign", "compare", "load_config", "run", "start",
           "ApacError", "InputError", "RunError"]
_ERRORS = ("ApacError", "InputError", "RunError")
_API = tuple(n for n in __all__ if n not in (*_ERRORS, "start"))


def __getattr__(name: str) -> Any:
    """The API's names, imported on first use (PEP 562)."""
    if name in _API:
        from . import api

        return getattr(api, name)
    if name in _ERRORS:
        from contract import errors

        return getattr(errors, name)
    raise AttributeError(f"module 'apac' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])


class _Function:
    """A name of the API that is also a module of the package (``apac.campaign`` is a function,
    ``apac/campaign.py`` a module): a data descriptor of the package, so that importing the
    module (``from apac.campaign import ...``, which goes on working through ``sys.modules``)
    cannot replace the function by the module, as the import system would by setting the
    package's attribute."""

    def __init__(self, module: str, name: str) -> None:
        self.module, self.name = module, name

    def __get__(self, package: Any, owner: Any = None) -> Any:
        import importlib

        return getattr(importlib.import_module(self.module, __name__), self.name)

    def __set__(self, package: Any, _submodule: Any) -> None:
        """The import system setting the submodule: it stays in ``sys.modules`` only."""


class _Package(types.ModuleType):
    """The package ``apac``, with its names that are also modules (see :class:`_Function`)."""

    campaign = _Function(".api", "campaign")
    start = _Function(".start", "start")


sys.modules[__name__].__class__ = _Package
