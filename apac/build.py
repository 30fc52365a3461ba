"""Factories: a validated :class:`RunConfig` -> model, drives, plant, joint-agent cores.

Used identically by the in-process run and by the plant and agent processes, so that every
transport runs the same objects.
"""

from __future__ import annotations

import numpy as np

from contract.messages import DriveCapabilities
from joint_agent.core import JointAgentCore
from joint_agent.law import APACJointController, PDJointController
from joint_agent.modes import ModeError, select_mode
from plant_sim.drive import Drive
from plant_sim.model import RobotModel
from plant_sim.simulator import PlantSimulator

from .config import ConfigError, JointConfig, RunConfig

CONTROLLERS = ("apac", "pd")


def build_model(cfg: RunConfig) -> RobotModel:
    """The robot model of a config."""
    return RobotModel.from_urdf(cfg.urdf, {j.name: j.actuator for j in cfg.joints},
                                gravity=cfg.gravity, coulomb_velocity=cfg.coulomb_velocity,
                                name=cfg.robot)


def build_drives(cfg: RunConfig) -> list[Drive]:
    """One emulated drive per joint."""
    return [Drive(j.name, j.drive, j.actuator) for j in cfg.joints]


def initial_state(cfg: RunConfig) -> tuple[np.ndarray, np.ndarray]:
    """The plant starts on the reference: ``q(0) = q_d(0)``, ``q'(0) = q_d'(0)``."""
    samples = [j.make_reference().sample(0.0) for j in cfg.joints]
    return np.array([s[0] for s in samples]), np.array([s[1] for s in samples])


def build_plant(cfg: RunConfig, model: RobotModel | None = None) -> PlantSimulator:
    """The plant simulator of a config, at its initial state."""
    model = model or build_model(cfg)
    q0, qdot0 = initial_state(cfg)
    return PlantSimulator(model, build_drives(cfg), cfg.control_period_s, cfg.substeps,
                          cfg.integrator, q0=q0, qdot0=qdot0)


def build_agent_core(cfg: RunConfig, joint: JointConfig, controller: str,
                     capabilities: DriveCapabilities) -> JointAgentCore:
    """Joint ``joint``'s agent core, its mode selected from the drive's capabilities.

    Raises
    ------
    ModeError
        The configured mode cannot be served by the drive.
    """
    if controller not in CONTROLLERS:
        raise ConfigError(f"--controller = {controller!r}: must be apac or pd")
    mode = select_mode(joint.mode, capabilities)
    h_known = capabilities.torque_constant if capabilities.torque_constant_known else None
    law: APACJointController | PDJointController
    if controller == "apac":
        law = APACJointController(
            joint.apac, mode, cfg.control_period_s,
            torque_constant=h_known if mode != "current" else None,
            torque_constant_initial=joint.torque_constant_initial,
            command_limit=capabilities.max_command)
    else:
        law = PDJointController(joint.pd, mode, cfg.control_period_s,
                                torque_constant_nominal=h_known or
                                joint.pd_torque_constant_nominal)
    return JointAgentCore(joint.name, law, joint.make_reference(), cfg.control_period_s)


def sampled_data_warnings(cfg: RunConfig, model: RobotModel, modes: list[str]) -> list[str]:
    """Continuous-time gains need ``K Tc / d_kk`` and ``K_v Tc / L_k`` well below 1
    (``docs/DESIGN.md`` section 3). Returns one warning line per violation (empty when the
    period is fine).

    ``d_kk`` is the smallest diagonal inertia seen along the reference (sampled).
    """
    data = model.create_data()
    refs = [j.make_reference() for j in cfg.joints]
    ts = np.linspace(0.0, cfg.duration_s, 41)
    samples = [[r.sample(float(t))[0] for r in refs] for t in ts]
    d_min = model.diagonal_inertia_range(data, samples)
    Tc = cfg.control_period_s
    lim = cfg.sampled_data_limit
    out = []
    for k, j in enumerate(cfg.joints):
        r = j.apac.K * Tc / d_min[k]
        if r > lim:
            out.append(f"warning: sampled-data limit: joint {j.name}: K*Tc/d_kk = "
                       f"{j.apac.K:g}*{Tc:g}/{d_min[k]:.4g} = {r:.3g} > {lim:g}; the "
                       f"continuous-time gains may diverge at this period (try Tc <= "
                       f"{lim * d_min[k] / j.apac.K:.3g} s)")
        if modes[k] == "voltage":
            rv = j.apac.K_v * Tc / j.actuator.inductance
            if rv > lim:
                out.append(f"warning: sampled-data limit: joint {j.name}: K_v*Tc/L = "
                           f"{j.apac.K_v:g}*{Tc:g}/{j.actuator.inductance:g} = {rv:.3g} > "
                           f"{lim:g} (try Tc <= {lim * j.actuator.inductance / j.apac.K_v:.3g} s)")
    return out


def reference_cycle_latency_s(n_agents: int) -> float:
    """Lockstep cycle latency p50 over Zenoh on loopback, as a line in the number of agents,
    fitted to the reference machine's figures (``docs/zenoh.md``; measured by
    ``benchmarks/lockstep_latency.py``)."""
    return 0.09e-3 + 0.13e-3 * n_agents


def realtime_bus_warnings(cfg: RunConfig, transport: str) -> list[str]:
    """A real-time run over a bus is limited by the bus round trip (``docs/DESIGN.md``
    section 4). Warn, with the numbers, when the deadline window is shorter than a cycle over
    the bus takes."""
    if transport != "zenoh":
        return []
    n = len(cfg.joints)
    fraction = cfg.transport.realtime_deadline_fraction
    window = fraction * cfg.control_period_s
    need = reference_cycle_latency_s(n)
    if window >= need:
        return []
    return [f"warning: realtime over zenoh: the deadline window is {1e3 * window:.3g} ms "
            f"({fraction:g} x Tc = {1e3 * cfg.control_period_s:.3g} ms), but a cycle over the "
            f"bus with {n} agents takes about {1e3 * need:.2g} ms on the reference machine "
            f"(benchmarks/lockstep_latency.py measures yours): most commands will be held; "
            f"use Tc >= {1e3 * need / fraction:.2g} ms or --clock lockstep"]


def resolve_modes(cfg: RunConfig, capabilities: list[DriveCapabilities]) -> list[str]:
    """Select every joint's mode (refusing, before the run, modes a drive cannot serve)."""
    modes = []
    for j, caps in zip(cfg.joints, capabilities):
        modes.append(select_mode(j.mode, caps))
    return modes


__all__ = ["CONTROLLERS", "ModeError", "build_agent_core", "build_drives", "build_model",
           "build_plant", "initial_state", "resolve_modes", "sampled_data_warnings"]
