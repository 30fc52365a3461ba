"""APAC-bus: decentralized adaptive joint control (APAC) of a simulated robot, one process per
joint agent, over Zenoh or CAN, or in one process.

The Python API (``docs/api.md``)::

    import apac

    cfg = apac.load_config("configs/two_link.toml", duration=2.0, transport="inproc")
    result = apac.run(cfg, out="runs/mine")
    result.outcome, result.metrics.rms_error_deg, result.telemetry()["joint1"].error

``load_config``, ``run``, ``compare``, ``campaign``, their results (``RunResult``,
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

__all__ = ["CampaignResult", "Comparison", "Config", "ConfigError", "JointSeries", "Metrics",
           "RunResult", "Telemetry", "campaign", "compare", "load_config", "run",
           "ApacError", "InputError", "RunError"]
_ERRORS = ("ApacError", "InputError", "RunError")
_API = tuple(n for n in __all__ if n not in _ERRORS)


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


class _Package(types.ModuleType):
    """The package ``apac``, whose name ``campaign`` is the API's function although a module
    ``apac/campaign.py`` exists: importing that module (``from apac.campaign import ...``,
    which keeps working through ``sys.modules``) would otherwise set ``apac.campaign`` to the
    module, and ``apac.campaign(...)`` would break once anything had imported it."""

    @property
    def campaign(self) -> Any:
        from .api import campaign

        return campaign

    @campaign.setter
    def campaign(self, _module: Any) -> None:
        """The import system setting the submodule: it stays in ``sys.modules`` only."""


sys.modules[__name__].__class__ = _Package
