"""The options of one ``apac`` command, typed (``apac.cli`` builds them from argparse; nothing
below the CLI sees an ``argparse.Namespace``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from bus.can.settings import with_overrides
from bus.registry import PortSettings
from joint_agent.modes import select_mode
from plant_sim.drive import Drive

from ..config import RunConfig


@dataclass(frozen=True)
class Options:
    """What the command line asked for.

    Attributes
    ----------
    config : Path
        The run configuration (TOML).
    controller : str
        The law (``apac.controllers``): an installed name or ``module:Class``; "" = the
        config's (``[controller] plugin``, else apac).
    drive, mode : str or None
        ``--drive`` (every drive's kind) and ``--mode`` overrides.
    duration_s, control_period_s : float or None
        ``--duration`` and ``--control-period`` overrides.
    drive_profile : str or None
        ``--drive-profile``: every drive's profile of non-idealities.
    substeps : int, "auto" or None
        ``--substeps``: the plant's steps per control period.
    transport : str
        A registered transport (``bus.registry``).
    clock : {"lockstep", "realtime"}
    out : Path or None
        The output folder (None: the default folder of the command).
    plots, progress, summary : bool
        Write plots, show a progress bar, print the run summary (``apac plant``).
    listen, connect : tuple of str
        Zenoh endpoints; ``zenoh_config`` a JSON5 Zenoh configuration file.
    can_interface, can_channel, can_allow_overload
        Overrides of ``[transport.can]``.
    joint : str or None
        ``apac agent``: the joint this agent controls.
    external : tuple of str
        ``apac run --external JOINT`` (repeatable over Zenoh): no agent for these joints;
        outside programs drive them.
    live_port : int or None
        ``apac run --live [PORT]``: serve the run to Foxglove on 127.0.0.1:PORT (None: off).
    params_from : Path or None
        ``apac run --params-from FILE``: replay a live run's ``param_changes``.
    live_params : bool
        ``apac agent --live-params``: apply the live gain changes the plant forwards (given by
        ``apac run`` when the run is ``--live`` or ``--params-from``).
    no_auth : bool
        ``apac run --no-auth``: a Zenoh run without per-run credentials and ACL.
    resume : bool
        ``apac agent``: restore the joint's checkpoint and re-arm its drive.
    checkpoint_dir : Path
        Where checkpoints are written.
    log_time : {"wall", "sim"} or None
        ``--log-time``: override of ``[telemetry] log_time``.
    """

    config: Path
    controller: str = "apac"
    drive: str | None = None
    mode: str | None = None
    duration_s: float | None = None
    control_period_s: float | None = None
    drive_profile: str | None = None
    substeps: int | str | None = None
    transport: str = "zenoh"
    clock: str = "lockstep"
    out: Path | None = None
    plots: bool = True
    progress: bool = True
    summary: bool = True
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    zenoh_config: str | None = None
    can_interface: str | None = None
    can_channel: str | None = None
    can_allow_overload: bool = False
    joint: str | None = None
    external: tuple[str, ...] = ()
    live_port: int | None = None
    params_from: Path | None = None
    live_params: bool = False
    no_auth: bool = False
    resume: bool = False
    checkpoint_dir: Path = Path("checkpoints")
    log_time: str | None = None

    def replace(self, **changes: object) -> Options:
        """A copy with ``changes``."""
        return dataclasses.replace(self, **changes)  # type: ignore[arg-type]

    def port_settings(self, cfg: RunConfig) -> PortSettings:
        """The resolved settings of this run's ports."""
        can = with_overrides(cfg.transport.can, self.can_interface, self.can_channel,
                             self.can_allow_overload)
        caps = tuple(Drive(j.name, j.drive, j.actuator).capabilities for j in cfg.joints)
        modes = tuple(select_mode(j.mode, c) for j, c in zip(cfg.joints, caps))
        return PortSettings(robot=cfg.robot, joints=tuple(cfg.joint_names),
                            control_period_s=cfg.control_period_s, clock=self.clock,
                            listen=self.listen, connect=self.connect,
                            zenoh_config=self.zenoh_config, zenoh=cfg.transport.zenoh, can=can,
                            duration_s=cfg.duration_s, cycles=cfg.cycles,
                            links=tuple(j.link for j in cfg.joints), modes=modes,
                            capabilities=caps)

    def child_argv(self, role: str = "agent") -> list[str]:
        """The options a child process of a distributed run repeats (``role`` "plant": the
        plant takes no ``--mode``: the agents choose it)."""
        argv = ["--controller", self.controller]  # the plant: its live parameters
        for flag, value in (("--drive", self.drive),
                            ("--mode", self.mode if role == "agent" else None),
                            ("--duration", self.duration_s),
                            ("--control-period", self.control_period_s),
                            ("--drive-profile", self.drive_profile),
                            ("--substeps", self.substeps),
                            ("--zenoh-config", self.zenoh_config),
                            ("--can-interface", self.can_interface),
                            ("--can-channel", self.can_channel),
                            ("--log-time", self.log_time if role == "plant" else None)):
            if value is not None:
                argv += [flag, str(value)]
        if self.can_allow_overload:
            argv.append("--can-allow-overload")
        return argv
