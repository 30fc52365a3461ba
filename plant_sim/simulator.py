"""The plant simulator: the robot, its drives and the simulated clock (no I/O).

One control period ``Tc`` is integrated in ``substeps`` fixed steps ``h = Tc / substeps`` with
every drive's command held constant (zero-order hold), as on a sampled drive. Each step is a
Strang splitting of the electrical and mechanical parts:

1. half a step of the armature currents, exactly (linear first-order with ``q'`` frozen):
   servo drives ``i' = omega_c (i_ref - i)``; H-bridge ``L i' = u - R i - B q'``;
2. a full step of the links with the currents frozen, by classical RK4 (default) or
   semi-implicit (symplectic) Euler;
3. the second electrical half step with the new ``q'``.

The electrical part is thus unconditionally stable for any current-servo bandwidth, and the
scheme is second order overall (fourth order in the mechanics alone).

Measurements (:meth:`PlantSimulator.measure`): with ideal drives the agents get the exact
state at the start of the cycle. When a drive has sensor or supply non-idealities
(``DriveConfig.senses``) the simulator takes its real path: at every substep boundary the
drive senses the current (noise, ADC; its servo acts on that measurement, i.e. drives the
true current to ``i_ref - (i_m - i)``), the servo's voltage ``R i + L w_c (i* - i) + B q'`` is
bounded by ``V_bus`` (past it the armature is integrated as an H-bridge at ``+-V_bus``, exactly
over the half step), and after every step the encoder quantises the position and the PLL
updates its velocity estimate. The state the drive sends at cycle c is the one of the boundary
``round(latency_s / h)`` substeps before the end of the period. Every draw of noise happens
inside :meth:`advance` (one per drive and boundary), so the measurements do not depend on
who reads them or when.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from operator import call as _call
from typing import Any

import numpy as np

from contract.errors import InputError
from contract.vocabulary import FAULT_STOPPED

from .drive import Drive, watchdog_latches
from .model import RobotModel

INTEGRATORS = ("rk4", "semi_implicit_euler")


class SimulatorError(InputError):
    """Invalid simulator parameters (one-line message)."""


class PlantSimulator:
    """Robot + drives + clock.

    Parameters
    ----------
    model : RobotModel
        Constant robot description.
    drives : sequence of Drive
        One per joint, in model order.
    control_period_s : float
        ``Tc``.
    substeps : int
        Integration steps per control period.
    integrator : {"rk4", "semi_implicit_euler"}
        Integrator of the link dynamics.
    q0, qdot0 : array_like, optional
        Initial joint positions and velocities (default zero).
    """

    # the attributes a period reads and writes, as slots; the others in the instance's dict,
    # fewer than 30 there (CPython 3.11 keeps an instance's attribute reads and writes
    # specialized only while its dict shares its keys, up to 30: the plant has some 45)
    __slots__ = ("q", "qdot", "current", "cycle", "t", "drives", "control_period_s", "model",
                 "substeps", "_references", "_fast_period", "_fast", "_q_out", "_qdot_out",
                 "_current_out", "_begin_checked", "_real", "_measured", "_mech", "_i_meas",
                 "_boundary", "_lag", "__dict__")

    def __init__(self, model: RobotModel, drives, control_period_s: float, substeps: int = 1,
                 integrator: str = "rk4", q0=None, qdot0=None):
        if len(drives) != model.n:
            raise SimulatorError(f"drives: {len(drives)} given for {model.n} joints")
        if not control_period_s > 0:
            raise SimulatorError(f"control_period_s = {control_period_s}: must be > 0")
        if int(substeps) < 1:
            raise SimulatorError(f"substeps = {substeps}: must be an integer >= 1")
        if integrator not in INTEGRATORS:
            raise SimulatorError(f"integrator = {integrator!r}: must be one of "
                                 f"{', '.join(INTEGRATORS)}")
        self.model = model
        self.data = model.create_data()
        self.drives: list[Drive] = list(drives)
        self.control_period_s = float(control_period_s)
        self.substeps = int(substeps)
        self.integrator = integrator
        n = model.n
        self.q = np.zeros(n) if q0 is None else np.array(q0, dtype=float)
        self.qdot = np.zeros(n) if qdot0 is None else np.array(qdot0, dtype=float)
        self.current = np.zeros(n)
        self.cycle = 0
        self.t = 0.0
        servo = np.array([d.has_current_servo for d in self.drives])
        self._servo = servo.astype(float)
        self._bridge = (~servo).astype(float)
        self._any_bridge = bool((~servo).any())
        self._all_bridge = bool((~servo).all())
        rate = np.where(servo, [d.omega_c for d in self.drives], model.R / model.L)
        self._h = self.control_period_s / self.substeps
        # the RK4 step's scalars as 0-d arrays: numpy multiplies an array by one a third
        # faster than by a Python float (the same float64 products)
        self._h_0d = np.array(self._h)
        self._h2 = np.array(0.5 * self._h)
        self._h6 = np.array(self._h / 6.0)
        self._two = np.array(2.0)
        self._decay_half = np.exp(-rate * 0.5 * self._h)
        self._bridge_B_over_R = self._bridge * model.B / model.R
        self._friction = model.friction_torque
        self._pin_model = model.pin_model
        self._aba = model.forward_dynamics  # pin.aba (mimic joints: M solved)
        self._mech = self._rk4_fast if integrator == "rk4" else self._sie_step
        # what each drive applies over a period: its current reference (servo) or voltage
        self._references = [d.current_reference if d.has_current_servo else d.voltage
                            for d in self.drives]
        self._real = any(d.config.senses for d in self.drives)
        self.measures_state = not self._real
        """True when :meth:`measure` reports the state itself (ideal drives)."""
        if self._real:
            self._init_sensing(rate)
        # ideal drives and RK4: the whole period (electrical halves, RK4) in compiled kernels
        # around numpy's tanh and Pinocchio's aba (plant_sim.kernels); None: the array form
        # (the drives' sensing path: its RK4 steps in the kernels, _rk4_fast)
        self._fast_period: Callable[[list[float]], None] | None = None
        if integrator == "rk4":
            kind = "servo" if not self._any_bridge else "bridge" if self._all_bridge else "mixed"
            self._init_kernels(kind)
            if not self._real:
                self._fast_period = self._compiled_period

    def _init_kernels(self, kind: str) -> None:
        """The work matrix of ``plant_sim.kernels`` with the model's and drives' constants,
        and the kernels' entry points (compiled or loaded from the cache once a process): the
        compiled period's (``_fast``) and the RK4 step's of the sensing path (``_rk4``)."""
        from . import kernels  # numba (about 0.3 s to import) only for a plant that runs

        model = self.model
        W = self._W = kernels.work_matrix(model.n)
        for row, values in ((kernels.DECAY, self._decay_half), (kernels.HT, model.h),
                            (kernels.RES, model.R), (kernels.B_OVER_R, self._bridge_B_over_R),
                            (kernels.SERVO, self._servo), (kernels.BRIDGE, self._bridge),
                            (kernels.COULOMB, model.coulomb), (kernels.VISCOUS, model.viscous),
                            (kernels.H, self._h), (kernels.H2, float(self._h2)),
                            (kernels.H6, float(self._h6)),
                            (kernels.INV_V, model.inv_coulomb_velocity),
                            (kernels.KIND, kernels.KINDS[kind])):
            W[row] = values
        # the stage's rows, in and out of numpy's tanh and Pinocchio's aba
        stage_rows = tuple(W[row] for row in (kernels.QS, kernels.VS, kernels.XS, kernels.SS,
                                              kernels.TS))
        # the stages of the period before its last: stage 4 ends a step and begins the next
        phases = (1, 2, 3, 4) * (self.substeps - 1) + (1, 2, 3)
        # the kernels take W by its address and n (plant_sim.kernels; W is held here), and the
        # accelerations by theirs (_accelerations); the period's commands are packed into W's
        # row REF (one pack, no array made a period)
        n = model.n
        aba, self._acc = self._accelerations(stage_rows[0], stage_rows[1], stage_rows[4])
        entry = kernels.entry_points()
        at, acc = W.ctypes.data, self._acc.ctypes.data
        qs, vs, xs, ss, ts = stage_rows
        stages = _stage_runner(at, n, qs, vs, xs, ss, ts, self._pin_model, self.data, aba, acc,
                               entry["torque"], entry["stage"])
        self._fast = (at, n, acc, stages, entry["begin"], entry["finish"], phases,
                      struct.Struct(f"={n}d").pack_into, W.data.cast("B"), kernels.REF * 8 * n)
        # (rk4_begin's dispatcher: the sensing path's vectors as they come)
        self._rk4 = (at, n, acc, stages, kernels.rk4_begin, entry["rk4_end"])
        # the vectors the last period wrote (float64, contiguous, one value a joint: the
        # entry point of begin takes them as they are); any other goes through begin's
        # dispatcher
        self._q_out: np.ndarray | None = None
        self._qdot_out: np.ndarray | None = None
        self._current_out: np.ndarray | None = None
        self._begin_checked = kernels.begin

    def _accelerations(self, q: np.ndarray, v: np.ndarray,
                       tau: np.ndarray) -> tuple[Callable[..., Any], np.ndarray]:
        """The forward dynamics the compiled period calls, and the vector it leaves its
        accelerations in (the kernels read them there): Pinocchio's ``aba`` writes them into
        ``data.ddq`` (the vector it returns is a copy of it), checked here once on the
        arguments ``q``, ``v``, ``tau``; otherwise (a model with mimic joints, or an ``aba``
        that does not) the result is copied into a vector of the plant's own."""
        pm, data, fd = self._pin_model, self.data, self._aba
        ddq = data.ddq
        if isinstance(ddq, np.ndarray) and ddq.dtype == np.float64 and ddq.shape == q.shape \
                and ddq.flags.c_contiguous:
            ddq.fill(np.nan)  # (what aba did not write stays nan: not equal to its result)
            a = fd(pm, data, q, v, tau)
            if np.shares_memory(data.ddq, ddq) and np.array_equal(a, ddq):
                return fd, ddq
        acc = np.zeros(q.shape[0])

        def into(pm: Any, data: Any, q: np.ndarray, v: np.ndarray, tau: np.ndarray) -> None:
            acc[:] = fd(pm, data, q, v, tau)

        return into, acc

    def _compiled_period(self, command: list[float]) -> None:
        """One period of ideal drives and RK4 in the kernels (``plant_sim.kernels``): per
        step, four stages of numpy's tanh, the torque kernel, Pinocchio's aba and the stage
        kernel (``finish`` after the last); tanh and torque only where the kernel before has
        not found tanh saturated (``kernels.SATURATED``). Bit for bit the array form
        (``simulator_test.py``)."""
        at, n, acc, stages, begin, finish, phases, load, W, at_ref = self._fast
        empty = np.empty
        load(W, at_ref, *command)  # the commands into W's row REF (as float64s)
        q, qdot, current = self.q, self.qdot, self.current
        if q is self._q_out and qdot is self._qdot_out and current is self._current_out:
            saturated = begin(at, n, q, qdot, current)
        else:  # set from outside: numba's dispatcher checks (and converts) the vectors' types
            saturated = self._begin_checked(at, n, q, qdot, current)
        stages(phases, saturated)  # every stage of the period
        # the period's state in new vectors (a holder of the old ones keeps them as they were)
        self.q, self.qdot, self.current = q, qdot, current = empty(n), empty(n), empty(n)
        self._q_out, self._qdot_out, self._current_out = q, qdot, current
        finish(at, n, acc, q, qdot, current)

    def _init_sensing(self, rate) -> None:
        h = self._h
        self._lag = []
        for d in self.drives:
            lag = int(math.floor(d.config.latency_s / h + 0.5))
            if lag > self.substeps:
                raise SimulatorError(
                    f"drive {d.joint}: latency_s = {d.config.latency_s:g}: must be <= the "
                    f"control period {self.control_period_s:g} s")
            if d.pll_kp * h > 1.0:
                raise SimulatorError(
                    f"drive {d.joint}: velocity_bandwidth_rad_s = "
                    f"{d.config.velocity_bandwidth_rad_s:g}: the PLL needs 2 w h <= 1 at the "
                    f"plant step h = {h:g} s (raise simulation.substeps)")
            self._lag.append(lag)
        self._bridge_decay_half = np.exp(-(self.model.R / self.model.L) * 0.5 * h)
        for k, d in enumerate(self.drives):
            d.reset_estimator(float(self.q[k]), float(self.qdot[k]))
        self._i_meas = [d.sense_current(0.0) for d in self.drives]
        self._boundary = self._boundary_sample(self._i_meas)  # the last boundary, raw
        self._measured = self._boundary

    def _boundary_sample(self, i_meas) -> tuple[list[float], list[float], list[float]]:
        drives = self.drives
        q = [d.encoder(float(x)) for d, x in zip(drives, self.q)]
        v = [d.pll_velocity if d.config.velocity_bandwidth_rad_s else float(x)
             for d, x in zip(drives, self.qdot)]
        return q, v, list(i_meas)

    def measure(self) -> tuple[list[float], list[float], list[float]]:
        """What the drives report for this cycle: joint positions, velocities and currents
        (the exact state with ideal drives; see the module docstring)."""
        if not self._real:
            return self.q.tolist(), self.qdot.tolist(), self.current.tolist()
        return self._measured

    def saturation_counts(self) -> dict[str, list[int]]:
        """Per kind of saturation, the count of every drive (``Drive.saturation_counts``)."""
        per = [d.saturation_counts() for d in self.drives]
        return {key: [p[key] for p in per] for key in per[0]} if per else {}

    # -- I/O-free ports ---------------------------------------------------------------------
    def apply_command(self, joint_index: int, mode: str, value: float) -> bool:
        """Give drive ``joint_index`` a command for the current cycle (held until replaced)."""
        return self.drives[joint_index].accept(mode, value, self.t, self.cycle)

    def stop_all(self, reason_bits: int = FAULT_STOPPED) -> None:
        """Latch every drive (policy stop): zero torque / zero voltage."""
        for d in self.drives:
            d.latch(reason_bits, self.t)

    # -- time -------------------------------------------------------------------------------
    def advance(self) -> list[int]:
        """Integrate one control period; returns the indices of drives that latched a
        watchdog fault at its end."""
        drives = self.drives
        refs = list(map(_call, self._references))  # each drive's reference() (no frame of its own)
        if self._fast_period is not None:  # ideal drives and RK4: plant_sim.kernels
            self._fast_period(refs)
            self.cycle += 1
            self.t = t = self.cycle * self.control_period_s
            return watchdog_latches(drives, t)
        i_ref = np.array(refs)
        # electrical target: i_inf = i_ref (servo) or (u - B q') / R (H-bridge)
        if not self._any_bridge:
            servo_target, bridge_u_over_R = i_ref, None
        elif self._all_bridge:
            servo_target, bridge_u_over_R = None, i_ref / self.model.R
        else:
            servo_target = self._servo * i_ref
            bridge_u_over_R = self._bridge * i_ref / self.model.R
        mech = self._mech
        if self._real:
            self._advance_real(i_ref, mech)
            self.cycle += 1
            self.t = self.cycle * self.control_period_s
            return watchdog_latches(drives, self.t)
        half = self._electrical_half
        h = self.model.h
        for _ in range(self.substeps):
            half(servo_target, bridge_u_over_R)
            mech(h * self.current)
            half(servo_target, bridge_u_over_R)
        self.cycle += 1
        self.t = self.cycle * self.control_period_s
        return watchdog_latches(drives, self.t)

    def _advance_real(self, command, mech) -> None:
        """One period with the drives' sensors and supply limits (module docstring)."""
        drives = self.drives
        n = len(drives)
        S = self.substeps
        h = self._h
        model = self.model
        R, L, B = model.R, model.L, model.B
        servo = [d.has_current_servo for d in drives]
        samples = [self._boundary]  # boundary 0 = the start of the period
        for _ in range(S):
            # the sensor's error at the boundary, held over the substep
            err = [m - float(i) for m, i in zip(self._i_meas, self.current)]
            for half in (0, 1):
                cur = self.current
                qd = self.qdot
                new = np.empty(n)
                for k in range(n):
                    i = float(cur[k])
                    if servo[k]:
                        # the servo drives the measured current to i_ref
                        target = command[k] - err[k]
                        vb = drives[k].config.bus_voltage_v
                        if vb:
                            u = R[k] * i + L[k] * drives[k].omega_c * (target - i) + B[k] * qd[k]
                            if u > vb or u < -vb:
                                if half == 0:
                                    drives[k].voltage_limited += 1
                                u = vb if u > 0 else -vb
                                inf = (u - B[k] * qd[k]) / R[k]
                                new[k] = inf + (i - inf) * self._bridge_decay_half[k]
                                continue
                        new[k] = target + (i - target) * self._decay_half[k]
                    else:
                        inf = (command[k] - B[k] * qd[k]) / R[k]
                        new[k] = inf + (i - inf) * self._decay_half[k]
                self.current = new
                if half == 0:
                    mech(model.h * self.current)
            for k, d in enumerate(drives):
                if d.config.velocity_bandwidth_rad_s:
                    d.track(d.encoder(float(self.q[k])), h)
            self._i_meas = [d.sense_current(float(x)) for d, x in zip(drives, self.current)]
            samples.append(self._boundary_sample(self._i_meas))
        lag = self._lag
        self._boundary = samples[S]
        self._measured = ([samples[S - lag[k]][0][k] for k in range(n)],
                          [samples[S - lag[k]][1][k] for k in range(n)],
                          [samples[S - lag[k]][2][k] for k in range(n)])

    def _electrical_half(self, servo_target, bridge_u_over_R):
        if servo_target is None:  # every joint on an H-bridge
            target = bridge_u_over_R - self._bridge_B_over_R * self.qdot
        elif bridge_u_over_R is None:  # every joint on a current servo
            target = servo_target
        else:  # mixed: i_inf = (u - B q') / R on the H-bridge joints
            target = (servo_target + bridge_u_over_R) - self._bridge_B_over_R * self.qdot
        self.current = target + (self.current - target) * self._decay_half

    def _acceleration(self, q, qdot, tau_motor):
        # links + rotors: D(q) q'' = tau_m - C q' - g - tau_f(q')      (Eq. 9a)
        tau = tau_motor - self._friction(qdot)
        return self._aba(self._pin_model, self.data, q, qdot, tau)

    def _rk4_step(self, tau_motor):
        # classical RK4 of D(q) q'' = tau_m - C q' - g - tau_f(q')      (Eq. 9a), with the
        # accelerations from Pinocchio's ABA called directly (no helper per stage)
        h, h2 = self._h_0d, self._h2
        q, v = self.q, self.qdot
        aba, pm, data, friction = self._aba, self._pin_model, self.data, self._friction
        a1 = aba(pm, data, q, v, tau_motor - friction(v))
        v2 = v + h2 * a1
        a2 = aba(pm, data, q + h2 * v, v2, tau_motor - friction(v2))
        v3 = v + h2 * a2
        a3 = aba(pm, data, q + h2 * v2, v3, tau_motor - friction(v3))
        v4 = v + h * a3
        a4 = aba(pm, data, q + h * v3, v4, tau_motor - friction(v4))
        h6, two = self._h6, self._two
        self.q = q + h6 * (v + two * (v2 + v3) + v4)
        self.qdot = v + h6 * (a1 + two * (a2 + a3) + a4)

    def _rk4_fast(self, tau_motor):
        """:meth:`_rk4_step` in the kernels (``kernels.rk4_begin``, the period's stages 1-3,
        ``rk4_end``): the same operations in the same order, the same bits
        (``simulator_test.py``), without numpy's call per 2-vector operation."""
        at, n, acc, stages, begin, end = self._rk4
        stages((1, 2, 3), begin(at, n, self.q, self.qdot, tau_motor))
        self.q, self.qdot = q, qdot = np.empty(n), np.empty(n)
        end(at, n, acc, q, qdot)

    def _sie_step(self, tau_motor):
        h = self._h
        self.qdot = self.qdot + h * self._acceleration(self.q, self.qdot, tau_motor)
        self.q = self.q + h * self.qdot


def _stage_runner(at: int, n: int, qs: np.ndarray, vs: np.ndarray, xs: np.ndarray,
                  ss: np.ndarray, ts: np.ndarray, pm: Any, data: Any, aba: Callable[..., Any],
                  acc: int, torque: Callable[..., Any],
                  stage: Callable[..., Any]) -> Callable[[tuple[int, ...], int], None]:
    """``run(phases, saturated)``: the RK4 stages that follow the kernel which made stage 1's
    arguments (``begin`` of a period, ``rk4_begin`` of a step), shared by both. Each stage is
    numpy's tanh and the torque kernel (skipped where the kernel before found tanh saturated:
    ``saturated`` is its return), Pinocchio's aba (accelerations at ``acc``) and, for each of
    ``phases``, the stage kernel; the last stage ends at its aba (``finish`` / ``rk4_end``
    read it). The arguments are the simulator's, held for its life (``_init_kernels``)."""
    tanh = np.tanh

    def run(phases: tuple[int, ...], saturated: int) -> None:
        for phase in phases:
            if not saturated:  # (saturated: the kernel wrote tanh's +-1 and the torque)
                tanh(xs, ss)
                torque(at, n)
            aba(pm, data, qs, vs, ts)  # its accelerations at acc (_accelerations)
            saturated = stage(at, n, acc, phase)
        if not saturated:
            tanh(xs, ss)
            torque(at, n)
        aba(pm, data, qs, vs, ts)

    return run
