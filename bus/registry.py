"""The transports a run can use, by name: ``inproc``, ``zenoh``, ``can`` (and room for more).

A :class:`Transport` says whether it runs one process per agent and, if so, how to open the
plant's and an agent's port (:class:`contract.ports.PlantPort`, :class:`contract.ports.AgentPort`)
from resolved, typed settings (:class:`PortSettings`). Port modules are imported only when a
port is opened, so choosing a transport costs nothing. A new transport registers itself with
:func:`register`; ``apac`` lists and selects what is registered here instead of branching on
names.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from contract.messages import DriveCapabilities, RunInfoMsg
from contract.ports import AgentPort, PlantPort

from .can.drive_link import DriveLink
from .can.settings import CanSettings
from .can.supervisor import supervisor_env
from .errors import BusConfigError, BusError
from .zenoh.session import ZenohSettings

__all__ = ["PortSettings", "Transport", "TRANSPORTS", "register", "get", "names",
           "distributed_names"]


@dataclass(frozen=True)
class PortSettings:
    """Everything a port needs, resolved (no config object, no command-line namespace).

    Attributes
    ----------
    robot : str
        Robot name (key prefix).
    joints : tuple of str
        Joint names in model order.
    control_period_s : float
        The control period.
    clock : str
        ``lockstep`` | ``realtime``.
    listen, connect : tuple of str
        Zenoh endpoints (``tcp/127.0.0.1:PORT``); ``zenoh_config`` a JSON5 file instead.
    zenoh : ZenohSettings
        ``[transport.zenoh]``.
    can : CanSettings
        ``[transport.can]`` with the command-line overrides.
    duration_s, cycles : float, int
        The run's length (0: unknown): the Zenoh plant answers them on ``apac/<robot>/run``.
    links, modes, capabilities : tuple
        Per joint: ``[drive] protocol`` / ``node_id``, the configured agent mode and the
        drive's capabilities (vendor protocols have no capability frames).
    """

    robot: str
    joints: tuple[str, ...]
    control_period_s: float
    clock: str = "lockstep"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config: str | None = None
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    can: CanSettings = field(default_factory=CanSettings)
    duration_s: float = 0.0
    cycles: int = 0
    links: tuple[DriveLink, ...] = ()
    modes: tuple[str, ...] = ()
    capabilities: tuple[DriveCapabilities, ...] = ()

    @property
    def vendor(self) -> bool:
        """The drives speak a vendor protocol (``[drive] protocol``: odrive | moteus)."""
        return bool(self.links) and self.links[0].protocol != "apac"

    def zenoh_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of the Zenoh ports."""
        return {"listen": list(self.listen) or None, "connect": list(self.connect) or None,
                "config_file": self.zenoh_config, "low_latency": self.zenoh.low_latency}


PlantFactory = Callable[[PortSettings, Sequence[DriveCapabilities], Callable[[str], Any]],
                        PlantPort]
AgentFactory = Callable[[PortSettings, str], AgentPort]


@dataclass(frozen=True)
class Transport:
    """One way of connecting the plant and the agents.

    Attributes
    ----------
    name : str
    distributed : bool
        One OS process per agent plus a plant process (False: everything in one process,
        direct calls; the reference every distributed run is compared with).
    plant_port, agent_port : callable or None
        Open the ports (distributed transports).
    environment : callable or None
        Checks made before any process starts, and environment variables every child gets.
    local : callable or None
        The plant's port and every agent's in this one process (``bus.inproc.InprocBus``:
        the in-process transport), from the settings and the drives' capabilities.
    help : str
        One line for ``--help``.
    """

    name: str
    distributed: bool
    plant_port: PlantFactory | None = None
    agent_port: AgentFactory | None = None
    environment: Callable[[PortSettings, Callable[[str], Any]], dict[str, str]] | None = None
    local: Callable[[PortSettings, Sequence[DriveCapabilities]], Any] | None = None
    help: str = ""


def _lazy(module: str, attr: str) -> Callable[..., Any]:
    def call(*args: Any, **kw: Any) -> Any:
        return getattr(importlib.import_module(module), attr)(*args, **kw)

    return call


def _opened(what: str, open_port: Callable[[], Any]) -> Any:
    """Open a port; a failure becomes one line (BusError, exit 1), a bad setting stays a
    BusConfigError (exit 2)."""
    try:
        return open_port()
    except BusConfigError:
        raise
    except Exception as exc:  # noqa: BLE001 - zenoh.ZError, can.CanError, OSError ...
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise BusError(f"{what}: cannot open the bus: {first} (endpoint unreachable, "
                       "wrong credentials, or the ACL refuses this user?)") from None


def _zenoh_plant(s: PortSettings, caps: Sequence[DriveCapabilities],
                 warn: Callable[[str], Any]) -> PlantPort:
    cls = _lazy("bus.zenoh.ports", "ZenohPlantPort")
    info = (RunInfoMsg(s.robot, s.duration_s, s.cycles, s.control_period_s, s.clock,
                       os.getpid()) if s.duration_s > 0 else None)
    port = _opened("plant", lambda: cls(s.robot, list(s.joints), list(caps),
                                        **s.zenoh_kwargs(), run_info=info))
    if not port.prebound:  # a plant started by hand, without `apac run`'s tokens
        warn("apac plant: warning: no session tokens ($APAC_SESSION_TOKENS): the first ready "
             "of each joint binds it, whoever sends it; start its agent first")
    return port


def _zenoh_agent(s: PortSettings, joint: str) -> AgentPort:
    cls = _lazy("bus.zenoh.ports", "ZenohAgentPort")
    return _opened(f"agent {joint}", lambda: cls(s.robot, joint, **s.zenoh_kwargs()))


def _can_plant(s: PortSettings, caps: Sequence[DriveCapabilities],
               warn: Callable[[str], Any]) -> PlantPort:
    if s.vendor:
        vendor = _lazy("bus.can.vendor_ports", "VendorPlantPort")
        return _opened("plant", lambda: vendor(s.can, list(s.joints), s.control_period_s,
                                               list(caps), list(s.links), list(s.modes),
                                               s.clock, warn))
    cls = _lazy("bus.can.apac.port", "CanPlantPort")
    return _opened("plant", lambda: cls(s.can, list(s.joints), s.control_period_s, list(caps),
                                        s.clock, warn))


def _can_agent(s: PortSettings, joint: str) -> AgentPort:
    if s.vendor:
        k = s.joints.index(joint)
        vendor = _lazy("bus.can.vendor_ports", "VendorAgentPort")
        return _opened(f"agent {joint}", lambda: vendor(s.can, joint, k, s.control_period_s,
                                                        s.links[k], s.capabilities[k]))
    cls = _lazy("bus.can.apac.port", "CanAgentPort")
    return _opened(f"agent {joint}", lambda: cls(s.can, joint, s.joints.index(joint),
                                                 s.control_period_s))


def _can_environment(s: PortSettings, warn: Callable[[str], Any]) -> dict[str, str]:
    if s.vendor:  # the vendor profile's bus load instead of the apac protocol's
        from .can.load_check import check_vendor_bus

        check_vendor_bus(s.links[0].protocol, len(s.joints), s.control_period_s, s.can, warn)
        s = dataclasses.replace(s, can=dataclasses.replace(s.can, allow_overload=True))
        return supervisor_env(s.can, len(s.joints), s.control_period_s, s.clock, None)
    return supervisor_env(s.can, len(s.joints), s.control_period_s, s.clock, warn)


TRANSPORTS: dict[str, Transport] = {}
"""The registered transports, by name."""


def register(t: Transport) -> Transport:
    """Add (or replace) a transport."""
    TRANSPORTS[t.name] = t
    return t


def _inproc(s: PortSettings, caps: Sequence[DriveCapabilities]) -> Any:
    from .inproc import InprocBus

    return InprocBus(s.joints, caps)


register(Transport("inproc", False, local=_inproc,
                   help="one process, direct calls (the reference)"))
register(Transport("zenoh", True, _zenoh_plant, _zenoh_agent,
                   help="one process per agent, Zenoh peers on loopback (msgpack)"))
register(Transport("can", True, _can_plant, _can_agent, _can_environment,
                   help="one process per agent, CAN frames (python-can: zenoh_can, socketcan)"))


def get(name: str) -> Transport:
    """The transport called ``name``.

    Raises
    ------
    BusConfigError
        No such transport (one line with the registered names).
    """
    try:
        return TRANSPORTS[name]
    except KeyError:
        raise BusConfigError(f"--transport = {name!r}: must be one of "
                             f"{', '.join(TRANSPORTS)}") from None


def names(distributed_only: bool = False) -> tuple[str, ...]:
    """The registered names (only the distributed ones if asked)."""
    return tuple(n for n, t in TRANSPORTS.items() if t.distributed or not distributed_only)


def distributed_names() -> tuple[str, ...]:
    """The names of the transports with one process per agent."""
    return names(distributed_only=True)
