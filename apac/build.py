"""Factories: a validated :class:`RunConfig` -> model, drives, plant, joint-agent cores.

Used identically by the in-process run and by the plant and agent processes, so that every
transport runs the same objects.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from contract.messages import DriveCapabilities
from joint_agent.core import JointAgentCore
from joint_agent.modes import ModeError, select_mode
from plant_sim.drive import Drive
from plant_sim.model import RobotModel
from plant_sim.simulator import PlantSimulator

from .config import JointConfig, RunConfig
from .controllers import build_law
from .runtime.host import BUS_CYCLE_SOURCE
from .sampled import VOLTAGE_MARGIN, current_loop_margin, voltage_loop_radius

if TYPE_CHECKING:
    from .runtime.host import BusCycleFigure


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
    """Joint ``joint``'s agent core, its mode selected from the drive's capabilities, its law
    the plug-in ``controller`` (an installed name or ``module:Class``, ``apac.controllers``).

    Raises
    ------
    ModeError
        The configured mode cannot be served by the drive.
    ConfigError
        The plug-in cannot be loaded, refuses its parameters or cannot command the mode.
    """
    mode = select_mode(joint.mode, capabilities)
    law = build_law(controller, joint, mode, cfg.control_period_s, capabilities)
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
    run at 1.1-1.5). Voltage mode adds both sides of the armature loop per joint
    (:func:`voltage_warnings`).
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
    diag = []
    for q in samples:
        M = model.mass_matrix(data, q)
        diag.append(np.diag(M))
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
    d_range = np.min(diag, axis=0), np.max(diag, axis=0)
    for k, j in enumerate(cfg.joints):
        if modes[k] == "voltage":
            out += voltage_warnings(j, Tc, float(d_range[0][k]), float(d_range[1][k]))
    return out


def voltage_warnings(j: JointConfig, Tc: float, d_min: float, d_max: float) -> list[str]:
    """Both sides of a voltage-mode joint's sampled loop (``docs/DESIGN.md`` section 3):
    ``K_v`` too large for ``Tc`` (an eigenvalue of the sampled armature + law loop outside the
    unit circle, :func:`apac.sampled.voltage_loop_radius`, at the smallest and largest
    ``d_kk`` along the reference, ``d^`` from 0 to ``d_kk``), or too small for the velocity
    loop (:func:`apac.sampled.current_loop_margin`)."""
    a, g = j.actuator, j.apac
    radius = max(voltage_loop_radius(
        d=d, h=a.joint_torque_constant, B=a.joint_back_emf_constant, B_v=a.viscous_friction,
        R=a.resistance, L=a.inductance, K=g.K, Lambda=g.Lambda, K_v=g.K_v, Tc=Tc, d_hat=dh,
        Q_u=g.Q_u, Q_Delta=g.Q_Delta, phi2=0.5 * g.beta)
        for d in (d_min, d_max) for dh in (d,))
    out = []
    if radius >= 1.0:
        e = math.exp(-a.resistance * Tc / a.inductance)
        out.append(f"warning: voltage loop: joint {j.name}: sampled-loop spectral radius = "
                   f"{radius:.4g} >= 1 (K_v = {g.K_v:g}, Tc = {Tc:g} s, L = {a.inductance:g} "
                   f"H): the sampled loop is unstable (the armature pole alone needs K_v < "
                   f"R (1 + a)/(1 - a) = {a.resistance * (1 + e) / (1 - e):.3g}, a = "
                   f"exp(-R Tc/L))")
    margin = current_loop_margin(R=a.resistance, L=a.inductance, K_v=g.K_v, K=g.K,
                                 Lambda=g.Lambda, d_min=d_min)
    if margin < VOLTAGE_MARGIN:
        need = VOLTAGE_MARGIN * (g.K / d_min + g.Lambda) * a.inductance - a.resistance
        out.append(f"warning: voltage loop: joint {j.name}: current loop (R + K_v)/L = "
                   f"{(a.resistance + g.K_v) / a.inductance:.4g} rad/s < {VOLTAGE_MARGIN:g} x "
                   f"the velocity loop K/d_min + Lambda = {g.K / d_min + g.Lambda:.4g} rad/s: "
                   f"K_v too small, the current lags the law (try K_v >= {need:.3g})")
    return out


def realtime_bus_warnings(cfg: RunConfig, transport: str,
                          measured: BusCycleFigure | None = None) -> list[str]:
    """A real-time run over a bus is limited by the bus round trip (``docs/DESIGN.md``
    section 4). With this host's measured lockstep cycle (``measured``,
    :func:`apac.runtime.host.read_bus_cycle`), warn, with its numbers, when the deadline window
    is shorter than a cycle over the bus took here. Without one, nothing is known of this
    host's speed: one note states the window and the agents it must serve, and how to
    measure."""
    if transport != "zenoh":
        return []
    n = len(cfg.joints)
    fraction = cfg.transport.realtime_deadline_fraction
    window = fraction * cfg.control_period_s
    where = (f"the deadline window is {1e3 * window:.3g} ms ({fraction:g} x Tc = "
             f"{1e3 * cfg.control_period_s:.3g} ms)")
    need = measured.estimate_s(n) if measured is not None else None
    if measured is None or need is None:
        return [f"note: realtime over zenoh: {where} for {n} agents; no bus cycle is "
                f"measured for this host (python {BUS_CYCLE_SOURCE} records one): a command "
                f"later than the window is held and counted as a deadline miss"]
    if window >= need:
        return []
    counts = ", ".join(str(k) for k in sorted(measured.p50_s))
    how = ("measured" if n in measured.p50_s
           else f"the line through the {counts}-agent figures measured")
    load = ("" if measured.load_average is None
            else f" at load average {measured.load_average:.3g}")
    return [f"warning: realtime over zenoh: {where}, but a lockstep cycle over the bus with "
            f"{n} agents takes {1e3 * need:.2g} ms (p50) on this host ({how} "
            f"{measured.measured_utc[:10]}{load} by {measured.source}, {measured.path}): "
            f"most commands will be held; use Tc >= {1e3 * need / fraction:.2g} ms or "
            f"--clock lockstep"]


def resolve_modes(cfg: RunConfig, capabilities: list[DriveCapabilities]) -> list[str]:
    """Select every joint's mode (refusing, before the run, modes a drive cannot serve)."""
    modes = []
    for j, caps in zip(cfg.joints, capabilities):
        modes.append(select_mode(j.mode, caps))
    return modes


__all__ = ["ModeError", "build_agent_core", "build_drives", "build_model",
           "build_plant", "initial_state", "resolve_modes", "sampled_data_warnings"]
