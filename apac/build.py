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
                                name=cfg.robot, locked=cfg.locked_joints)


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
    """Continuous-time gains need the sampled loops well inside their stability region
    (``docs/DESIGN.md`` section 3). Returns one warning line per violation (empty when the
    period is fine).

    The velocity loop of ``s = e' + Lambda e`` has the gain ``K_eff = K + Lambda d^`` (Eq. 15:
    ``-K s`` and the ``d^ v'`` term with ``v' = q_d'' - Lambda e'``; ``d^ ~ d_kk`` once APAC
    has adapted) and the joints couple through ``M^-1``: the figure is the spectral radius
    ``rho(Tc M^-1 K_eff)``, the largest over configurations sampled along the reference
    (it reduces to ``K Tc / d_kk + Lambda Tc`` for one joint). The sampled first-order loop
    ``s+ = (1 - Tc rho) s`` is stable for ``Tc rho < 2``; the warning comes at
    ``4 x sampled_data_limit`` (2 by default: the boundary itself, since this figure is larger
    than the old diagonal ``K Tc / d_kk``, which the limit was set for, and the shipped configs
    run at 1.1-1.5). Voltage mode adds ``K_v Tc / L_k`` per joint (limit as set).
    """
    data = model.create_data()
    refs = [j.make_reference() for j in cfg.joints]
    ts = np.linspace(0.0, cfg.duration_s, 41)
    samples = [np.array([r.sample(float(t))[0] for r in refs]) for t in ts]
    Tc = cfg.control_period_s
    lim = cfg.sampled_data_limit
    K = np.array([j.apac.K for j in cfg.joints])
    Lam = np.array([j.apac.Lambda for j in cfg.joints])
    worst, worst_q = 0.0, samples[0]
    for q in samples:
        M = model.mass_matrix(data, q)
        K_eff = K + Lam * np.diag(M)
        r = float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, np.diag(K_eff))))))
        if r > worst:
            worst, worst_q = r, q
    out = []
    clim = 4.0 * lim
    if worst * Tc > clim:
        out.append(f"warning: sampled-data limit: Tc*rho(M^-1 K_eff) = {Tc:g}*{worst:.4g} = "
                   f"{worst * Tc:.3g} > {clim:g} (K_eff = K + Lambda d_kk, at q = "
                   f"[{', '.join(f'{x:.3g}' for x in worst_q)}] rad); the continuous-time "
                   f"gains may diverge at this period (try Tc <= {clim / worst:.3g} s)")
    for k, j in enumerate(cfg.joints):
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
