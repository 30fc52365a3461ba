"""The memory layout of the compiled APAC step (``joint_agent.kernel``): which gain or
adaptive scalar sits at which index of its ``params`` and ``state`` vectors.

Kept apart from the kernel so that reading a controller's state, or a config that names the
gains, does not import numba (about 0.5 s of a process's start).
"""

import numpy as np

# -- layout of ``params`` (float64): gains and constants of one joint ---------------------------
P_LAMBDA = 0  # slope of s = e' + Lambda e
P_K = 1  # feedback gain on s (Eq. 15)
P_BOUNDARY = 2  # boundary layer b of sat(s / b); 0: sgn(s)
P_MODE = 3  # 0 torque, 1 current, 2 voltage
P_H_KNOWN = 4  # 1: the torque constant is known (not adapted)
P_STEP_D = 5  # Tc Q_D, Tc Q_C, Tc Q_Delta, Tc Q_u: forward-Euler steps of Eq. 18 / 32
P_STEP_C = 6
P_STEP_DELTA = 7
P_STEP_U = 8
P_LEAK = 9  # 1 - Tc sigma (sigma-modification)
P_SIGMA = 10
P_WEIGHT_BOUND = 11  # |w| projection bound (0: off)
P_D_MIN = 12  # projection d_min <= w^_D.phi <= d_max (0: off)
P_D_MAX = 13
P_TC = 14  # control period
P_Q_H = 15  # adaptation gain of h^ (Eq. 25)
P_H_LEAK = 16  # leakage of h^ toward h^(0)
P_H_MIN = 17  # projection interval of h^
P_H_MAX = 18
P_H0 = 19  # h^(0)
P_RHO = 20  # Gamma^' = |s| / rho
P_EQ32 = 21  # -1: Eq. 32 as derived, +1: as printed
P_K_V = 22  # current-error gain (Eq. 31)
P_FREEZE = 23  # 1: freeze the adaptation at the command limit
P_FREEZE_LIMIT = 24  # that limit
N_PARAMS = 25

MODE_CODES = {"torque": 0.0, "current": 1.0, "voltage": 2.0}

# -- layout of ``state`` (float64): the adaptive scalars and what the step reports ---------------
S_SLIDING_GAIN = 0  # Gamma^
S_TORQUE_CONSTANT = 1  # h^
S_SLIDING_VARIABLE = 2  # s of the last step
S_DESIRED_TORQUE = 3  # tau_d of the last step
S_FROZEN = 4  # adaptation steps skipped at the command limit
N_STATE = 5


def new_params() -> np.ndarray:
    """A zeroed ``params`` vector (layout ``P_*``)."""
    return np.zeros(N_PARAMS)


def new_state() -> np.ndarray:
    """A zeroed ``state`` vector (layout ``S_*``)."""
    return np.zeros(N_STATE)


# -- what ``joint_agent.hot.hot_step`` returns besides a command's length ----------------------
HOT_SLOW = -1  # not the usual cycle; nothing was changed (the agent takes its full path)
HOT_NONFINITE = -2  # the law stepped and its command is not finite (never sent)
