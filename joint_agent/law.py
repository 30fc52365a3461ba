"""The control law of one joint: APAC (paper Eq. 15, 18, 24, 25, 31, 32) and the PD baseline.

Everything here is local to joint k: the inputs are the joint's own position, velocity and (in
voltage mode) armature current, its own desired trajectory and time. Nothing from any other
joint. The objects are plain (no I/O, no clock): a caller supplies ``t`` and the measurements
once per control period and gets the command back.

Discretisation: the adaptation laws are integrated by forward Euler with the control period
``Tc``; the command of a cycle uses the adaptive state *before* that cycle's update.

Signs: every adaptation law is derived from the Lyapunov function of the paper (Eq. 20, 27, 35)
with ``w~ = w - w^`` and the closed loop ``d s' + c s = (tau - tau_d) - w~_D.phi v' - w~_C.phi v
- w~_Delta.phi - K s - Gamma^ sgn(s) + eps`` (Eq. 17). They agree with the paper except Eq. 32:
with ``z = i - i_d`` the armature closed loop is ``L z' = -w~_u.phi - h^ s - K_v z``, and
``V' = ... - z w~_u.phi - w~_u Q_u^-1 w^_u'`` vanishes only for ``w^_u' = -Q_u phi (i - i_d)``;
the printed ``-Q_u phi (i_d - i)`` has the opposite sign and diverges (kept, for the test that
shows it, as ``eq32_sign="printed"``).

In voltage mode with an unknown torque constant the torque error is
``tau - tau_d = h~ i_d + h z = h~ i + h^ z``; the ``h^ z s`` part is cancelled by the ``-h^ s``
term of Eq. 31 and the remaining ``h~ s i`` by Eq. 25 written with the measured current ``i``
(in current mode ``i = i_d`` and this is Eq. 25 as printed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from contract.controller import ControllerContext, ControllerError, JointControllerBase
from contract.settings import check_ranges, setting
from contract.vocabulary import LIVE_GAINS, MODES

from . import kernel_layout as layout
from .basis import TimeBasis

STATE_FORMAT_VERSION = 1

_compiled_step: Any = None  # joint_agent.kernel's entry point, loaded by the first controller


def _apac_step() -> Any:
    """The compiled step of Eq. 15-32 (``joint_agent.kernel``): numba is imported, and the
    kernel compiled or loaded from its cache, when the first controller is built (before any
    run's loop), not when a config that names the gains is read."""
    global _compiled_step
    if _compiled_step is None:
        from .kernel import step_entry_point

        _compiled_step = step_entry_point()
    return _compiled_step


class _StateScalar:
    """One scalar of a controller's kernel state vector (``_state[index]``, layout
    ``kernel_layout.S_*``) read and written as an attribute, converted by ``kind``."""

    def __init__(self, index: int, kind: type, doc: str) -> None:
        self.index, self.kind, self.__doc__ = index, kind, doc

    def __get__(self, obj: Any, owner: Any = None) -> Any:
        return self if obj is None else self.kind(obj._state[self.index])

    def __set__(self, obj: Any, value: float) -> None:
        obj._state[self.index] = value


@dataclass(frozen=True)
class APACGains:
    """Gains of one joint's APAC (paper Section 4 notation; Q_* are scalars times identity).

    Attributes
    ----------
    Lambda : float
        Sliding-surface slope, ``s = e' + Lambda e``.
    K : float
        Feedback gain on ``s`` (Eq. 15).
    Q_D, Q_C, Q_Delta : float
        Adaptation gains of the weights of d_kk, c_kk and Delta_k (Eq. 18).
    rho : float
        Adaptation gain of the sliding gain, ``Gamma^' = |s| / rho`` (Eq. 18).
    beta : int
        Number of Chebyshev basis functions.
    horizon_s : float
        Approximation horizon ``T_h`` of the time basis.
    basis_period_s : float or None
        Periodic basis option: argument from the phase of a reference of this period.
    basis_kind : {"chebyshev", "fourier"}
        ``fourier``: a Fourier series of that phase (``joint_agent.basis``).
    boundary_layer : float
        ``b`` of ``sat(s / b)``; 0 gives ``sgn(s)`` (Remark 5).
    K_v : float
        Current-error gain of the voltage law (Eq. 31).
    Q_u : float
        Adaptation gain of the voltage weights (Eq. 32, corrected sign).
    Q_h : float
        Adaptation gain of the torque-constant estimate (Eq. 25).
    h_min, h_max : float
        Projection interval of the torque-constant estimate, ``0 < h_min < h_max``.
    sigma : float
        Sigma-modification leakage of every weight and of Gamma (0 = off, the paper's laws).
    weight_bound : float
        Projection of every weight onto ``[-weight_bound, weight_bound]`` (0 = off).
    eq32_sign : str
        ``"derived"`` (default, Lyapunov-consistent) or ``"printed"`` (the paper's typo).
    d_hat_min : float
        Projection of ``w^_D`` keeping ``d^_kk = w^_D.phi >= d_hat_min`` (0 = off): a noisy
        ``v'`` can drive the inertia estimate negative, which turns the feedforward around.
    d_hat_max : float
        Projection keeping ``d^_kk <= d_hat_max`` (0 = off): a velocity that lags (a drive's
        PLL) biases ``v' s`` and lets ``d^`` grow, and with it the velocity-loop gain
        ``K + Lambda d^``, until the loop outruns the estimator.
    h_leak : float
        Leakage of the torque-constant estimate back to ``h^(0)``,
        ``h^' = Q_h i s - h_leak (h^ - h^(0))`` (0 = off): bounds its drift under noise.
    freeze_on_saturation : bool
        Freeze every adaptation law while the command is at the drive's advertised limit
        (``command_limit`` of the controller): the saturated loop is open and the weights
        would wind up.
    """

    Lambda: float = setting(75.0, exclusive_minimum=0.0, doc="slope of s = e' + Lambda e")
    K: float = setting(100.0, exclusive_minimum=0.0, doc="feedback gain on s (Eq. 15)")
    Q_D: float = setting(10.0, minimum=0.0, doc="adaptation gain of w_D (Eq. 18)")
    Q_C: float = setting(10.0, minimum=0.0, doc="adaptation gain of w_C (Eq. 18)")
    Q_Delta: float = setting(25.0, minimum=0.0, doc="adaptation gain of w_Delta (Eq. 18)")
    rho: float = setting(1.0, exclusive_minimum=0.0, doc="Gamma' = |s| / rho (Eq. 18)")
    beta: int = setting(15, minimum=1, maximum=200, doc="number of basis functions")
    horizon_s: float = setting(4.0, exclusive_minimum=0.0, doc="T_h of the time basis [s]")
    basis_period_s: float | None = setting(None, exclusive_minimum=0.0, optional=True,
                                           doc="periodic basis: the reference's period [s]")
    basis_kind: str = setting("chebyshev", choices=("chebyshev", "fourier"))
    boundary_layer: float = setting(0.0, minimum=0.0, doc="b of sat(s/b); 0: sgn(s)")
    K_v: float = setting(50.0, exclusive_minimum=0.0, doc="current-error gain (Eq. 31)")
    Q_u: float = setting(50.0, minimum=0.0, doc="adaptation gain of w_u (Eq. 32)")
    Q_h: float = setting(1.0, minimum=0.0, doc="adaptation gain of h^ (Eq. 25)")
    h_min: float = setting(0.05, exclusive_minimum=0.0, doc="lower bound of h^")
    h_max: float = setting(100.0, exclusive_minimum=0.0, doc="upper bound of h^")
    sigma: float = setting(0.0, minimum=0.0, doc="sigma-modification leakage (0: off)")
    weight_bound: float = setting(0.0, minimum=0.0, doc="|w| projection bound (0: off)")
    eq32_sign: str = setting("derived", choices=("derived", "printed"),
                             doc="sign of Eq. 32: the Lyapunov-derived one, or the paper's")
    d_hat_min: float = setting(0.0, minimum=0.0,
                               doc="projection keeping d^ = w_D.phi >= this (0: off)")
    d_hat_max: float = setting(0.0, minimum=0.0,
                               doc="projection keeping d^ = w_D.phi <= this (0: off)")
    h_leak: float = setting(0.0, minimum=0.0, doc="leakage of h^ toward h^(0) [1/s] (0: off)")
    freeze_on_saturation: bool = setting(
        False, doc="freeze the adaptation while the command is at the drive's limit")

    def __post_init__(self):
        check_ranges(self, ControllerError)  # each field's declared range
        if self.d_hat_max and not self.d_hat_min < self.d_hat_max:
            raise ControllerError(f"d_hat_min = {self.d_hat_min}, d_hat_max = {self.d_hat_max}: "
                                  "need d_hat_min < d_hat_max")
        if not self.h_min < self.h_max:
            raise ControllerError(f"h_min = {self.h_min}, h_max = {self.h_max}: need h_min < h_max")
        if self.basis_kind == "fourier" and self.basis_period_s is None:
            raise ControllerError("basis_period_s: the fourier basis needs the reference's "
                                  "period")


def noise_boundary_layer(Lambda: float, position_step: float,
                         velocity_bandwidth: float = 0.0) -> float:
    """The boundary layer ``b`` of ``sat(s / b)`` (Remark 5) that one encoder count cannot
    cross: the switching term then never chatters on quantisation noise alone.

    An error of one count ``delta`` in the position moves ``s = e' + Lambda e`` by
    ``Lambda delta / 2`` (rounding: at most half a count) and, through a PLL of bandwidth
    ``w`` (critically damped), kicks the velocity estimate by at most ``2 w delta`` (the
    response of ``kp = 2 w`` to a position step). Rule::

        b = (2 w + Lambda / 2) delta      (w = 0: exact velocity)

    Parameters
    ----------
    Lambda : float
        Slope of the sliding surface.
    position_step : float
        ``delta = 2 pi / (cpr N)`` [rad] (0: exact position, then ``b = 0``).
    velocity_bandwidth : float
        PLL bandwidth [rad/s] (0: the velocity is exact).

    Returns
    -------
    float
    """
    return (2.0 * velocity_bandwidth + 0.5 * Lambda) * position_step


class APACJointController(JointControllerBase):
    """Decentralized adaptive partitioned approximation controller of one joint (the
    ``apac`` plug-in of ``contract.controller``: its parameters are :class:`APACGains`,
    from ``[controller]``; it offers the compiled usual cycle of ``joint_agent.hot``).

    Parameters
    ----------
    gains : APACGains
        The joint's gains.
    mode : {"torque", "current", "voltage"}
        Actuator mode: the command is a joint torque [N m] (Eq. 15), an armature current [A]
        with an unknown torque constant (Eq. 24-25), or an armature voltage [V] (Eq. 31-32).
    control_period_s : float
        Sampling period ``Tc``; the adaptation laws are integrated by forward Euler with it.
    torque_constant : float, optional
        ``h_kk = N K_t`` when it is known to the controller (voltage mode: then not adapted).
    torque_constant_initial : float, optional
        Initial estimate ``h^(0)`` in current mode and in voltage mode with unknown ``h``.
    command_limit : float, optional
        The drive's command limit (``DriveCapabilities.max_command``); with
        ``gains.freeze_on_saturation`` the adaptation stops while ``|command| >= it``.

    Notes
    -----
    State (exported by :meth:`export_state`): the weight matrix ``weights`` whose rows are
    ``w^_D, w^_C, w^_Delta``, the voltage weights ``voltage_weights`` (``w^_u``), the adaptive
    sliding gain ``sliding_gain`` (``Gamma^``) and ``torque_constant_estimate`` (``h^``).
    """

    name = "apac"
    Params = APACGains
    modes = MODES
    live_params = LIVE_GAINS

    @classmethod
    def create(cls, ctx: ControllerContext) -> APACJointController:
        """Joint ``ctx.joint``'s APAC: the drive's torque constant when it knows it (not in
        current mode, where Eq. 25 adapts it), else ``h^(0)`` of the config."""
        h_known = ctx.torque_constant
        return cls(ctx.params, ctx.mode, ctx.control_period_s,
                   torque_constant=h_known if ctx.mode != "current" else None,
                   torque_constant_initial=ctx.torque_constant_initial,
                   command_limit=ctx.capabilities.max_command)

    @classmethod
    def config_params(cls, joint: Any) -> APACGains:
        """The joint's gains from ``[controller]`` (resolved by the config loader)."""
        return joint.apac

    def __init__(self, gains: APACGains, mode: str, control_period_s: float,
                 torque_constant: float | None = None,
                 torque_constant_initial: float | None = None,
                 command_limit: float | None = None):
        if mode not in MODES:
            raise ControllerError(f"mode = {mode!r}: must be one of {', '.join(MODES)}")
        if not control_period_s > 0:
            raise ControllerError(f"control_period_s = {control_period_s}: must be > 0")
        if mode == "torque" and torque_constant is None:
            torque_constant = 1.0  # torque mode never divides by h: the drive converts
        self.gains = gains
        self.mode = mode
        self.control_period_s = float(control_period_s)
        self.torque_constant_known = torque_constant is not None
        if self.torque_constant_known:
            assert torque_constant is not None
            h0 = float(torque_constant)
        elif torque_constant_initial is not None:
            h0 = float(torque_constant_initial)
        else:
            raise ControllerError(
                f"torque_constant_initial: required in {mode} mode when the torque constant "
                "is unknown")
        if not self.torque_constant_known and not gains.h_min <= h0 <= gains.h_max:
            raise ControllerError(
                f"torque_constant_initial = {h0}: must lie in [h_min, h_max] = "
                f"[{gains.h_min}, {gains.h_max}]")
        self._h0 = h0
        # sampled at t = cycle * Tc: the rows come from precomputed blocks (equal to the bit)
        self.basis = TimeBasis(gains.beta, gains.horizon_s, gains.basis_period_s,
                               gains.basis_kind, step_s=self.control_period_s)
        b = gains.beta
        Tc = self.control_period_s
        # forward-Euler adaptation steps, one per row of `weights` (Eq. 18)
        self._step_gains = (Tc * gains.Q_D, Tc * gains.Q_C, Tc * gains.Q_Delta, Tc * gains.Q_u)
        self._leak = 1.0 - Tc * gains.sigma  # sigma-modification: w' = ... - sigma w
        self._eq32 = -1.0 if gains.eq32_sign == "derived" else 1.0
        # the law's arrays, views of one vector: the weights W, the gains (the compiled step,
        # joint_agent.kernel, reads them from one vector, layout kernel_layout.P_*) and the
        # state (S_*); the compiled usual cycle (joint_agent.hot) takes the vector whole
        self._views(np.zeros(4 * b + layout.N_PARAMS + layout.N_STATE))
        self._moved = False  # the vector moved into a compiled cycle's buffer (move_law_into)
        self._freeze_limit = (command_limit if gains.freeze_on_saturation and command_limit
                              else None)
        self._step = _apac_step()
        self._fill_params()
        self.torque_constant_estimate = h0

    def _views(self, vector: np.ndarray) -> None:
        """The law's arrays as views of ``vector``: ``W`` (4 x beta), ``params``, ``state``."""
        b = self.gains.beta
        self._arrays = vector
        self._W = vector[:4 * b].reshape(4, b)
        self._params = vector[4 * b:4 * b + layout.N_PARAMS]
        self._state = vector[4 * b + layout.N_PARAMS:]

    @property
    def law_size(self) -> int:
        """The length of the law's vector (float64s: ``W``, ``params``, ``state``)."""
        return len(self._arrays)

    def move_law_into(self, vector: np.ndarray) -> None:
        """Keep the law's vector in ``vector`` from now on (float64, :attr:`law_size` long, C
        contiguous), its values copied in: the compiled usual cycle's work buffer
        (``joint_agent.hot``), so that its call unboxes one array, not two. Once only: a
        second compiled cycle of this controller would leave the first one a stale copy.

        Raises
        ------
        ValueError
            The vector has moved already, or ``vector`` is not of that form.
        """
        if self._moved:
            raise ValueError("the law's vector is in a compiled cycle's buffer already")
        if vector.dtype != np.float64 or vector.shape != self._arrays.shape \
                or not vector.flags.c_contiguous:
            raise ValueError(f"the law's vector: {self.law_size} contiguous float64s")
        vector[:] = self._arrays
        self._views(vector)
        self._moved = True

    def _fill_params(self) -> None:
        """Write the gains into the kernel's ``params`` vector (layout ``kernel_layout.P_*``)."""
        g, p, K = self.gains, self._params, layout
        p[K.P_LAMBDA], p[K.P_K], p[K.P_BOUNDARY] = g.Lambda, g.K, g.boundary_layer
        p[K.P_MODE] = K.MODE_CODES[self.mode]
        p[K.P_H_KNOWN] = 1.0 if self.torque_constant_known else 0.0
        p[K.P_STEP_D:K.P_STEP_U + 1] = self._step_gains
        p[K.P_LEAK], p[K.P_SIGMA], p[K.P_WEIGHT_BOUND] = self._leak, g.sigma, g.weight_bound
        p[K.P_D_MIN], p[K.P_D_MAX] = g.d_hat_min, g.d_hat_max
        p[K.P_TC], p[K.P_Q_H], p[K.P_H_LEAK] = self.control_period_s, g.Q_h, g.h_leak
        p[K.P_H_MIN], p[K.P_H_MAX], p[K.P_H0] = g.h_min, g.h_max, self._h0
        p[K.P_RHO], p[K.P_EQ32], p[K.P_K_V] = g.rho, self._eq32, g.K_v
        p[K.P_FREEZE] = 0.0 if self._freeze_limit is None else 1.0
        p[K.P_FREEZE_LIMIT] = 0.0 if self._freeze_limit is None else self._freeze_limit

    # -- the adaptive scalars and what the last step reports (views of the kernel's state) ----
    sliding_gain = _StateScalar(layout.S_SLIDING_GAIN, float,
                                "``Gamma^``, the adaptive sliding gain (Eq. 18).")
    torque_constant_estimate = _StateScalar(
        layout.S_TORQUE_CONSTANT, float,
        "``h^``, the estimate of ``h_kk = N K_t`` (Eq. 25; the known value when known).")
    last_sliding_variable = _StateScalar(layout.S_SLIDING_VARIABLE, float,
                                         "``s`` of the last :meth:`command` (Eq. 15).")
    last_desired_torque = _StateScalar(layout.S_DESIRED_TORQUE, float,
                                       "``tau_d`` of the last :meth:`command` (Eq. 15).")
    frozen_cycles = _StateScalar(
        layout.S_FROZEN, int,
        "Adaptation steps skipped at the command limit (``freeze_on_saturation``).")

    # -- the law ---------------------------------------------------------------------------
    def command(self, t: float, q: float, qdot: float, q_d: float, qdot_d: float,
                qddot_d: float, current: float | None = None, adapt: bool = True) -> float:
        """One control period: the command for this cycle, then the adaptation step.

        Parameters
        ----------
        t : float
            Time [s] (basis argument).
        q, qdot : float
            Measured joint position [rad] and velocity [rad/s].
        q_d, qdot_d, qddot_d : float
            Desired position, velocity, acceleration of this joint.
        current : float, optional
            Measured armature current [A]; required in voltage mode.
        adapt : bool
            False freezes the adaptive state for this period (the drive reports a fault: its
            output is zero, and adapting then would wind the weights up).

        Returns
        -------
        float
            Joint torque [N m], armature current [A] or armature voltage [V] by mode.
        """
        if current is None:
            if self.mode == "voltage":
                raise ControllerError("current: voltage mode needs the measured current")
            current = 0.0  # not read in torque and current mode
        # Eq. 15, 18, 24, 25, 31, 32 in one compiled call (joint_agent/kernel.py)
        return self._step(self._W, self.basis(t), self._params, self._state, q, qdot, q_d,
                          qdot_d, qddot_d, current, adapt)

    @property
    def params(self) -> APACGains:
        """The gains in force (:class:`APACGains`)."""
        return self.gains

    def compiled_cycle(self, core: Any) -> Any:
        """The agent's usual cycle in one compiled call (``joint_agent.hot.HotCycle``), or
        None on a big-endian host."""
        from .hot import HotCycle

        return HotCycle.of(core)

    def set_params(self, **changes: float) -> APACGains:
        """:meth:`set_gains` (the interface's name)."""
        return self.set_gains(**changes)

    def set_gains(self, **changes: float) -> APACGains:
        """Swap live gains (``K`` and / or ``Lambda``) between two cycles.

        The law reads ``gains.K`` and ``gains.Lambda`` at every :meth:`command`, so the new
        values act from the next cycle on; the adaptive state (weights, Gamma^, h^) is kept.

        Parameters
        ----------
        **changes : float
            New values, by gain name (only ``K`` and ``Lambda``).

        Returns
        -------
        APACGains
            The new gains.

        Raises
        ------
        ControllerError
            Another name, or a value that is not > 0 (one line).
        """
        for name in changes:
            if name not in LIVE_GAINS:
                raise ControllerError(f"{name}: not a live gain (only {', '.join(LIVE_GAINS)})")
        new: dict[str, Any] = {k: float(v) for k, v in changes.items()}
        self.gains = replace(self.gains, **new)
        self._fill_params()
        return self.gains

    @property
    def weights(self) -> np.ndarray:
        """``[w^_D; w^_C; w^_Delta]`` (a 3 x beta view of the adaptive state)."""
        return self._W[:3]

    @property
    def voltage_weights(self) -> np.ndarray:
        """``w^_u`` of Eq. 31-32 (a view)."""
        return self._W[3]

    # -- state -----------------------------------------------------------------------------
    def export_state(self) -> dict:
        """The adaptive state as plain Python types (exact float round trip)."""
        return {
            "format": STATE_FORMAT_VERSION,
            "controller": "apac",
            "mode": self.mode,
            "beta": self.gains.beta,
            "weights_D": [float(x) for x in self.weights[0]],
            "weights_C": [float(x) for x in self.weights[1]],
            "weights_Delta": [float(x) for x in self.weights[2]],
            "voltage_weights": [float(x) for x in self.voltage_weights],
            "sliding_gain": float(self.sliding_gain),
            "torque_constant_estimate": float(self.torque_constant_estimate),
        }

    def restore_state(self, state: dict) -> None:
        """Restore a state written by :meth:`export_state` (checked, exact)."""
        if state.get("format") != STATE_FORMAT_VERSION or state.get("controller") != "apac":
            raise ControllerError(
                f"state format = {state.get('format')!r}: expected apac format "
                f"{STATE_FORMAT_VERSION}")
        if state.get("mode") != self.mode:
            raise ControllerError(f"state mode = {state.get('mode')!r}: this joint runs "
                                  f"{self.mode!r}")
        b = self.gains.beta
        rows = []
        for key in ("weights_D", "weights_C", "weights_Delta", "voltage_weights"):
            arr = np.asarray(state.get(key, ()), dtype=float)
            if arr.shape != (b,) or not np.all(np.isfinite(arr)):
                raise ControllerError(f"state {key}: must be {b} finite numbers")
            rows.append(arr)
        gamma = float(state["sliding_gain"])
        h_hat = float(state["torque_constant_estimate"])
        if not (math.isfinite(gamma) and gamma >= 0):
            raise ControllerError(f"state sliding_gain = {gamma}: must be finite and >= 0")
        if not math.isfinite(h_hat) or h_hat <= 0:
            raise ControllerError(f"state torque_constant_estimate = {h_hat}: must be > 0")
        self._W[:] = np.vstack(rows)
        self.sliding_gain = gamma
        self.torque_constant_estimate = h_hat


@dataclass(frozen=True)
class PDGains:
    """Decoupled PD baseline ``tau = -K s``, ``s = e' + Lambda e`` (paper Fig. 7-8 use
    Lambda = 1; the comparisons of this project default to APAC's Lambda)."""

    # the same defaults as APAC's: the comparison uses equal gains
    K: float = setting(APACGains.K, exclusive_minimum=0.0, doc="gain on s")
    Lambda: float = setting(APACGains.Lambda, exclusive_minimum=0.0, doc="slope of s")
    K_v: float = setting(APACGains.K_v, exclusive_minimum=0.0, doc="current-loop gain")
    torque_constant_nominal: float | None = setting(
        None, exclusive_minimum=0.0, optional=True,
        doc="h used by PD in current mode (default: h^(0))")

    def __post_init__(self):
        check_ranges(self, ControllerError)


class PDJointController(JointControllerBase):
    """Decoupled PD baseline of one joint, in any actuator mode.

    Torque mode: ``tau = -K s``. Current mode: ``i = -K s / h_nominal``. Voltage mode: a
    proportional current loop around it, ``u = -K_v (i - i_d)`` with ``i_d = -K s / h_nominal``
    (no feedforward of any kind: this is the baseline the paper compares against).
    """

    name = "pd"
    Params = PDGains
    modes = MODES
    live_params = LIVE_GAINS

    @classmethod
    def create(cls, ctx: ControllerContext) -> PDJointController:
        """Joint ``ctx.joint``'s PD: it converts torque with the drive's torque constant
        when the drive knows it, else with ``torque_constant_nominal`` (default ``h^(0)``)."""
        p = ctx.params
        h = ctx.torque_constant or p.torque_constant_nominal or ctx.torque_constant_initial
        return cls(p, ctx.mode, ctx.control_period_s, torque_constant_nominal=h)

    @classmethod
    def config_params(cls, joint: Any) -> PDGains:
        """The joint's gains from ``[pd]`` over ``[controller]`` (the config loader's)."""
        return joint.pd

    def __init__(self, gains: PDGains, mode: str, control_period_s: float,
                 torque_constant_nominal: float = 1.0):
        if mode not in MODES:
            raise ControllerError(f"mode = {mode!r}: must be one of {', '.join(MODES)}")
        self.gains = gains
        self.mode = mode
        self.control_period_s = float(control_period_s)
        self.torque_constant_nominal = float(torque_constant_nominal)

    @property
    def params(self) -> PDGains:
        """The gains in force (:class:`PDGains`)."""
        return self.gains

    def set_params(self, **changes: float) -> PDGains:
        """New live gains (``K`` and / or ``Lambda``) from the next cycle on."""
        for name in changes:
            if name not in LIVE_GAINS:
                raise ControllerError(f"{name}: not a live gain (only {', '.join(LIVE_GAINS)})")
        self.gains = replace(self.gains, **{k: float(v) for k, v in changes.items()})
        return self.gains

    def command(self, t, q, qdot, q_d, qdot_d, qddot_d, current=None, adapt=True) -> float:
        """Command of one period (same signature as :meth:`APACJointController.command`)."""
        g = self.gains
        s = (qdot - qdot_d) + g.Lambda * (q - q_d)
        self.last_sliding_variable = s
        tau = -g.K * s
        self.last_desired_torque = tau
        if self.mode == "torque":
            return float(tau)
        i_d = tau / self.torque_constant_nominal
        if self.mode == "current":
            return float(i_d)
        if current is None:
            raise ControllerError("current: voltage mode needs the measured current")
        return float(-g.K_v * (current - i_d))

    def export_state(self) -> dict:
        """PD has no adaptive state."""
        return {"format": STATE_FORMAT_VERSION, "controller": "pd", "mode": self.mode}

    def restore_state(self, state: dict) -> None:
        """Nothing to restore beyond checking the format."""
        if state.get("controller") != "pd":
            raise ControllerError("state controller: expected 'pd'")

