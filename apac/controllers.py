"""Loading a controller plug-in by name (``contract.controller``).

A name is either

- an entry point of the group ``apac.controllers`` (this project registers ``apac`` and
  ``pd`` in its pyproject.toml; installing a package that registers one makes
  ``--controller NAME`` available), or
- ``module:Class``, imported from the interpreter's path (``PYTHONPATH``; the processes of
  a distributed run inherit it and load the plug-in by the same name).

The plug-in's parameters come from ``[controller.params]`` with
``[joints.<j>.controller.params]`` over it, checked against its ``Params`` dataclass by the
configuration's schema engine: an unknown key or a value outside its declared range is one
line naming the key, exit 2, as for the built-in tables. The built-ins state theirs in
``[controller]`` and ``[pd]`` (``config_params``).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import inspect
from importlib import metadata
from typing import Any, cast

from contract.controller import ControllerContext, JointController, JointControllerPlugin
from contract.messages import DriveCapabilities
from contract.vocabulary import MODES

from .config.schema import ConfigError, check_table, schema_of

GROUP = "apac.controllers"
"""The entry-point group of controller plug-ins."""

_OWN = {"apac": "joint_agent.law:APACJointController",
        "pd": "joint_agent.law:PDJointController"}
"""This project's own entries of :data:`GROUP` (pyproject.toml). They resolve without scanning
the installed distributions (some 75 ms a process, paid by every agent process at its start),
also in a source tree that is not installed, and another package cannot shadow them."""


def available() -> dict[str, str]:
    """The controller names installed (entry points of :data:`GROUP`): name -> target."""
    found = {ep.name: ep.value for ep in metadata.entry_points(group=GROUP)}
    return {**found, **_OWN}


def _import(spec: str, target: str) -> Any:
    """``module:attr`` imported; one-line :class:`ConfigError` when it is not there."""
    module, _, attr = target.partition(":")
    try:
        obj: Any = importlib.import_module(module)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except ImportError as exc:
        raise ConfigError(f"--controller = {spec!r}: cannot import {module!r} ({exc}); "
                          "is it installed or on PYTHONPATH?") from None
    except AttributeError:
        raise ConfigError(f"--controller = {spec!r}: module {module!r} has no "
                          f"{attr!r}") from None
    return obj


@functools.cache
def load_plugin(spec: str) -> JointControllerPlugin:
    """The plug-in class of ``spec`` (an installed name or ``module:Class``).

    Raises
    ------
    ConfigError
        Not installed, not importable, or not a :class:`JointControllerPlugin` (one line).
    """
    if ":" in spec:
        module, _, attr = spec.partition(":")
        if not module or not attr:
            raise ConfigError(f"--controller = {spec!r}: must be a name or module:Class")
        target = spec
    elif spec in _OWN:
        target = _OWN[spec]
    else:
        names = available()
        if spec not in names:
            raise ConfigError(f"--controller = {spec!r}: not an installed controller; "
                              f"installed: {', '.join(sorted(names))} (or give module:Class)")
        target = names[spec]
    cls: Any = _import(spec, target)
    missing = [m for m in ("name", "Params", "modes", "live_params", "create", "config_params")
               if not hasattr(cls, m)]
    if missing or not inspect.isclass(cls):
        raise ConfigError(f"--controller = {spec!r}: {target} is not a controller plug-in "
                          f"(missing {', '.join(missing) or 'a class'}; see "
                          "contract.controller.JointControllerPlugin)")
    plugin: Any = cls  # checked member by member below
    if not dataclasses.is_dataclass(plugin.Params):
        raise ConfigError(f"--controller = {spec!r}: {target}.Params must be a dataclass")
    bad = [m for m in plugin.modes if m not in MODES]
    if bad or not plugin.modes:
        raise ConfigError(f"--controller = {spec!r}: {target}.modes = {plugin.modes!r}: each "
                          f"must be one of {', '.join(MODES)}")
    return cast(JointControllerPlugin, plugin)


def resolve_params(spec: str, joint: Any) -> Any:
    """Joint ``joint``'s parameters for plug-in ``spec``: the built-ins' own tables, or the
    plug-in's ``[controller.params]`` over its ``Params`` defaults (checked, one line)."""
    plugin = load_plugin(spec)
    own = plugin.config_params(joint)
    if own is not None:
        return own
    key = f"joints.{joint.name}.controller.params"
    values = check_table(key, dict(joint.controller_params), schema_of(plugin.Params), True)
    try:
        return plugin.Params(**values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{key}: {exc}") from None


def live_values(spec: str, joints: Any) -> list[dict[str, float] | None]:
    """Per joint, the live parameters of plug-in ``spec`` with their configured values
    (None for every joint of a law without live parameters): what ``--live`` serves."""
    plugin = load_plugin(spec)
    names = tuple(plugin.live_params)
    if not names:
        return [None for _ in joints]
    return [{n: float(getattr(resolve_params(spec, j), n)) for n in names} for j in joints]


def check_controller(spec: str, joints: Any) -> None:
    """Refuse, before the run, a plug-in that cannot be loaded or parameters it refuses."""
    for j in joints:
        resolve_params(spec, j)


def build_law(spec: str, joint: Any, mode: str, control_period_s: float,
              capabilities: DriveCapabilities) -> JointController:
    """Joint ``joint``'s law of plug-in ``spec`` in ``mode`` (ConfigError: a mode it cannot
    command)."""
    plugin = load_plugin(spec)
    if mode not in plugin.modes:
        raise ConfigError(f"joints.{joint.name}: controller {spec!r} cannot command {mode} "
                          f"mode (it commands {', '.join(plugin.modes)}); set the joint's "
                          "mode or drive.kind")
    ctx = ControllerContext(joint=joint.name, mode=mode, control_period_s=control_period_s,
                            capabilities=capabilities, params=resolve_params(spec, joint),
                            torque_constant_initial=joint.torque_constant_initial)
    law = plugin.create(ctx)
    if not isinstance(law, JointController):  # every member of the protocol, once per joint
        missing = [m for m in ("mode", "live_params", "params", "command", "export_state",
                               "restore_state", "set_params", "compiled_cycle")
                   if not hasattr(law, m)]
        raise ConfigError(f"--controller = {spec!r}: {type(law).__name__} from create() is "
                          f"not a JointController (missing {', '.join(missing)}; "
                          "contract.controller.JointControllerBase has the defaults)")
    return law


__all__ = ["GROUP", "available", "build_law", "check_controller", "live_values",
           "load_plugin", "resolve_params"]
