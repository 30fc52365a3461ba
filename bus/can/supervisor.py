"""The supervisor's side of a CAN run with one process per agent: checks and environment."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..errors import BusConfigError
from .load_check import check_bus_load
from .settings import CanSettings

__all__ = ["supervisor_env"]


def supervisor_env(s: CanSettings, n_joints: int, control_period_s: float, clock: str,
                   warn: Callable[[str], Any] | None = None) -> dict[str, str]:
    """Checks and environment of a CAN run with one process per agent (the supervisor's).

    Refuses (BusConfigError, exit 2) the ``virtual`` interface (its buses connect one process
    only), a missing socketcan interface, and an overloaded bus; for ``zenoh_can`` returns
    ``{APAC_CAN_ZENOH_ENDPOINT: endpoint}`` for every child: the variable's value if it is
    already set (so that ``python -m can.logger -i zenoh_can`` can be attached), else a free
    loopback port.
    """
    if s.interface == "virtual":
        raise BusConfigError("--can-interface virtual: python-can's virtual bus connects the "
                             "buses of one process only, and apac run starts one process per "
                             "agent: use zenoh_can (the default) or socketcan")
    if s.interface == "socketcan" and not Path("/sys/class/net", s.channel_name).exists():
        raise BusConfigError(f"--can-interface socketcan: no network interface "
                             f"{s.channel_name!r} (a virtual one: modprobe vcan; ip link add dev "
                             "vcan0 type vcan; ip link set up vcan0)")
    check_bus_load(n_joints, control_period_s, s, warn, clock)
    if s.interface != "zenoh_can":
        return {}
    # here, so that importing this module (bus.registry does) loads neither Zenoh nor python-can
    from ..zenoh.session import endpoint, free_tcp_port
    from .interfaces.zenoh_can import ENV_ENDPOINT

    return {ENV_ENDPOINT: os.environ.get(ENV_ENDPOINT) or endpoint(free_tcp_port())}
