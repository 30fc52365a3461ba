"""The plant simulator's link integrator and the friction it applies, on a one-joint pendulum.

The pendulum is a URDF written into ``tmp_path``: one revolute joint about z, a 1 kg link
with its centre of mass 0.5 m along x and ``I_zz = 0.02 kg m^2`` about it, so the joint
inertia is ``0.02 + 1 * 0.5^2 = 0.27 kg m^2`` plus the reflected rotor inertia. Its drive is a
torque drive commanded zero: the armature current starts at zero and its exact electrical
half steps keep it at zero, so every step of :class:`PlantSimulator` is the link step alone.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant_sim import kernels
from plant_sim.drive import Drive, DriveConfig
from plant_sim.model import ActuatorParams, RobotModel
from plant_sim.simulator import PlantSimulator

PENDULUM_URDF = """<?xml version="1.0"?>
<robot name="pendulum">
  <link name="base"/>
  <link name="arm">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/>
    </inertial>
  </link>
  <joint name="hinge" type="revolute">
    <parent link="base"/>
    <child link="arm"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-100" upper="100" effort="1000" velocity="1000"/>
  </joint>
</robot>
"""
LINK_INERTIA = 0.02 + 1.0 * 0.5 ** 2  # about the joint [kg m^2]


def pendulum(tmp_path, gravity=(0.0, -9.81, 0.0), **actuator) -> RobotModel:
    """The one-joint pendulum of the module doc (gravity along -y: it swings in x-y)."""
    path = tmp_path / "pendulum.urdf"
    path.write_text(PENDULUM_URDF)
    return RobotModel.from_urdf(path, {"hinge": ActuatorParams(**actuator)}, gravity=gravity)


def simulator(model: RobotModel, control_period_s: float, substeps: int, q0: float,
              qdot0: float) -> PlantSimulator:
    """A simulator whose torque drive stays at zero command (no watchdog in the way)."""
    drive = Drive("hinge", DriveConfig("torque", watchdog_s=1e9), model.actuators[0])
    return PlantSimulator(model, [drive], control_period_s, substeps=substeps,
                          integrator="rk4", q0=[q0], qdot0=[qdot0])


def final_state(model, substeps: int, cycles: int, control_period_s: float, q0: float,
                qdot0: float) -> np.ndarray:
    sim = simulator(model, control_period_s, substeps, q0, qdot0)
    for _ in range(cycles):
        sim.advance()
    assert sim.current[0] == 0.0  # the electrical part stayed out of the way
    return np.array([sim.q[0], sim.qdot[0]])


def test_rk4_link_step_is_fourth_order_on_a_large_swing(tmp_path):
    """A swing of 90 degrees amplitude (released horizontal, at rest) of the pendulum over 1 s,
    at h = Tc / substeps = 20, 10, 5 ms, against the same run at h = 20 ms / 64: halving h
    must divide the error by ~16 (fourth order). A second-order scheme (e.g. the midpoint
    rule, or equal weights 1/4, in place of the 1/6, 1/3, 1/3, 1/6 weights) divides it by
    ~4."""
    model = pendulum(tmp_path)
    Tc, cycles = 0.02, 50
    ref = final_state(model, 64, cycles, Tc, 0.0, 0.0)
    # it swung through the bottom (-pi/2) and is on its way back from the far side (-pi)
    assert -math.pi < ref[0] < -math.pi / 2 and ref[1] > 1.0, ref
    errors = [float(np.max(np.abs(final_state(model, n, cycles, Tc, 0.0, 0.0) - ref)))
              for n in (1, 2, 4)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    orders = [math.log2(r) for r in ratios]
    assert min(ratios) > 10.0, (errors, orders)
    assert all(3.5 < p < 4.6 for p in orders), (errors, orders)
    assert 1e-8 < errors[2] < errors[1] < errors[0] < 1e-3, errors


def test_rk4_link_step_against_the_closed_form_viscous_decay(tmp_path):
    """No gravity, viscous friction only: ``I q'' = -B_v q'`` has ``q'(t) = v0 exp(-t/tau)``,
    ``q(t) = q0 + v0 tau (1 - exp(-t/tau))`` with ``tau = I / B_v`` = 0.1 s here; the error
    at t = 0.5 s must fall ~16x per halving of h."""
    B_v, rotor = 2.7, 0.0
    model = pendulum(tmp_path, gravity=(0.0, 0.0, 0.0), viscous_friction=B_v,
                     rotor_inertia=rotor)
    tau = (LINK_INERTIA + rotor) / B_v
    Tc, cycles, q0, v0 = 0.025, 20, 0.3, 4.0
    t = Tc * cycles
    exact = np.array([q0 + v0 * tau * (1.0 - math.exp(-t / tau)), v0 * math.exp(-t / tau)])
    errors = [float(np.max(np.abs(final_state(model, n, cycles, Tc, q0, v0) - exact)))
              for n in (1, 2, 4)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    assert min(ratios) > 10.0, (errors, ratios)
    assert errors[0] < 1e-3, errors


def test_simulator_applies_the_sliding_friction_exactly(tmp_path):
    """No gravity, B_c = B_v = 0.5, moving at q' >> v_eps (tanh = 1): ``I q'' = -B_c - B_v q'``
    with ``I`` = 0.27 + rotor 0.03 = 0.30 kg m^2, so ``q'(t) = (v0 + B_c/B_v) exp(-t B_v/I) -
    B_c/B_v`` and ``q(t) = q0 + (v0 + B_c/B_v)(I/B_v)(1 - exp(-t B_v/I)) - (B_c/B_v) t``."""
    B_c, B_v, rotor = 0.5, 0.5, 0.03
    model = pendulum(tmp_path, gravity=(0.0, 0.0, 0.0), coulomb_friction=B_c,
                     viscous_friction=B_v, rotor_inertia=rotor)
    inertia = LINK_INERTIA + rotor
    for sign in (1.0, -1.0):  # friction is odd
        v0, q0 = 2.0 * sign, 0.1
        sim = simulator(model, 0.001, 1, q0, v0)
        for _ in range(400):
            sim.advance()
        t = sim.t
        r = B_c / B_v * sign
        decay = math.exp(-t * B_v / inertia)
        q_exact = q0 + (v0 + r) * (inertia / B_v) * (1.0 - decay) - r * t
        v_exact = (v0 + r) * decay - r
        assert 0.5 < abs(v_exact) < 0.6  # still sliding, well slowed down
        assert sim.qdot[0] == pytest.approx(v_exact, abs=1e-10)
        assert sim.q[0] == pytest.approx(q_exact, abs=1e-10)


@pytest.mark.parametrize("v0", [2e-4, -5e-4, 1.5e-3])
def test_simulator_applies_the_smoothed_coulomb_friction(tmp_path, v0):
    """Near rest, in the tanh boundary layer (v_eps = 1e-3 rad/s): one 0.1 us step
    gives the acceleration ``-(B_c tanh(q'/v_eps) + B_v q') / I`` at the initial state (to
    1e-3: the step is far shorter than the layer's time constant I v_eps / B_c = 0.6 ms)."""
    B_c, B_v, rotor, v_eps = 0.5, 0.5, 0.03, 1e-3
    path = tmp_path / "pendulum.urdf"
    path.write_text(PENDULUM_URDF)
    act = ActuatorParams(coulomb_friction=B_c, viscous_friction=B_v, rotor_inertia=rotor)
    model = RobotModel.from_urdf(path, {"hinge": act}, gravity=(0.0, 0.0, 0.0),
                                 coulomb_velocity=v_eps)
    h = 1e-7
    sim = simulator(model, h, 1, 0.0, v0)
    sim.advance()
    measured = (sim.qdot[0] - v0) / h
    expected = -(B_c * math.tanh(v0 / v_eps) + B_v * v0) / (LINK_INERTIA + rotor)
    assert measured == pytest.approx(expected, rel=1e-3)


@pytest.mark.parametrize("config", ["two_link.toml", "arm3.toml", "biped6.toml"])
def test_the_kernels_rk4_step_equals_the_array_form_to_the_bit(config):
    """``_rk4_fast`` (the kernels' RK4 step: what ``advance`` runs with the drives' sensing)
    against ``_rk4_step`` (the numpy 2-vector form): random states, velocities from inside
    the Coulomb smoothing (1e-4 rad/s) to 10 rad/s, random motor torques; positions and
    velocities equal to the bit."""
    from apac.build import build_model, build_plant
    from apac.config import load_config
    from tests.conftest import CONFIGS

    cfg = load_config(CONFIGS / config)
    plant = build_plant(cfg, build_model(cfg))
    n = plant.model.n
    rng = np.random.default_rng(14)
    for _ in range(500):
        q = rng.normal(size=n)
        v = rng.normal(size=n) * rng.choice([1e-4, 1e-2, 1.0, 10.0])
        tau = rng.normal(size=n) * 5.0
        plant.q, plant.qdot = q.copy(), v.copy()
        plant._rk4_step(tau)
        expected = plant.q, plant.qdot
        plant.q, plant.qdot = q.copy(), v.copy()
        plant._rk4_fast(tau)
        assert np.array_equal(plant.q, expected[0]) and np.array_equal(plant.qdot, expected[1])


def _fast_and_array_plants(config: str, drive: str | None, substeps: int):
    """Two plants of a config: the compiled period (what ``advance`` runs with ideal drives)
    and the array form (``_fast_period = None``: ``_electrical_half`` and ``_rk4_step``)."""
    import dataclasses

    from apac.build import build_model, build_plant, resolve_modes
    from apac.config import load_config
    from tests.conftest import CONFIGS

    cfg = dataclasses.replace(load_config(CONFIGS / config, drive_kind=drive),
                              substeps=substeps)
    fast, arrays = (build_plant(cfg, build_model(cfg)) for _ in range(2))
    assert fast._fast_period is not None
    arrays._fast_period = None
    arrays._mech = arrays._rk4_step
    return fast, arrays, resolve_modes(cfg, [d.capabilities for d in fast.drives])


KINDS = [("two_link.toml", "torque"), ("two_link.toml", "current"),
         ("two_link.toml", "voltage"), ("arm3.toml", None), ("biped6.toml", None)]
"""Current servos (torque, current), H-bridges, both (arm3), six joints (biped6)."""


@pytest.mark.parametrize("config, drive", KINDS)
@pytest.mark.parametrize("substeps", [1, 3])
def test_the_compiled_period_equals_the_array_form_to_the_bit(config, drive, substeps):
    """The period in ``plant_sim.kernels`` against the array form: 400 periods of random
    commands, with a latched drive half way; state and currents equal to the bit at every
    period."""
    fast, arrays, modes = _fast_and_array_plants(config, drive, substeps)
    _periods_equal(fast, arrays, modes, np.random.default_rng(14), 400, stop_at=200)
    assert fast.cycle == arrays.cycle == 400 and fast.t == arrays.t


def _periods_equal(fast, arrays, modes, rng, periods: int, stop_at: int = -1) -> None:
    """``periods`` periods of random commands on both plants (every drive stopped at period
    ``stop_at``): state and currents equal to the bit at every period."""
    for c in range(periods):
        u = rng.normal(size=len(modes)) * 5.0
        for plant in (fast, arrays):
            for k, mode in enumerate(modes):
                plant.apply_command(k, mode, float(u[k]))
            if c == stop_at:
                plant.stop_all()
            plant.advance()
        for name in ("q", "qdot", "current"):
            assert np.array_equal(getattr(fast, name), getattr(arrays, name)), (c, name)


@pytest.mark.parametrize("own", [False, True])
def test_the_compiled_period_reads_the_accelerations_where_the_dynamics_leaves_them(own):
    """The kernels read a stage's accelerations at an address: Pinocchio's ``aba`` leaves
    them in ``data.ddq``, which is read in place; a forward dynamics that does not (``own``:
    the mimic models' mass matrix solved) has them copied into a vector of the plant's own.
    Either way the periods equal the array form's to the bit."""
    from plant_sim.model import _mimic_forward_dynamics

    fast, arrays, modes = _fast_and_array_plants("arm3.toml", None, 2)
    if own:
        for plant in (fast, arrays):
            plant._aba = _mimic_forward_dynamics
        fast._init_kernels("mixed")
    assert np.shares_memory(fast._acc, fast.data.ddq) is not own
    _periods_equal(fast, arrays, modes, np.random.default_rng(16), 100)
    assert np.all(np.isfinite(fast.q)) and not np.array_equal(fast.q, np.zeros(3))


def _one_period_equal(fast, arrays, modes, state, u) -> None:
    """One period of both plants from ``state`` (q, q', i, set from outside) at the commands
    ``u``: the state and currents after it equal to the bit."""
    q, v, i = state
    for plant in (fast, arrays):
        plant.q, plant.qdot, plant.current = q.copy(), v.copy(), i.copy()
        for k, mode in enumerate(modes):
            plant.apply_command(k, mode, float(u[k]))
        plant.advance()
    for name in ("q", "qdot", "current"):
        assert np.array_equal(getattr(fast, name), getattr(arrays, name)), name


@pytest.mark.parametrize("config, drive", KINDS)
@pytest.mark.parametrize("substeps", [1, 2])
def test_the_compiled_period_from_random_states_equals_the_array_form(config, drive,
                                                                       substeps):
    """One period from 300 random states each (positions, velocities from inside the Coulomb
    smoothing, 1e-4 rad/s, to 10 rad/s, currents) at random commands: equal to the bit. The
    state is set from outside as a test or a resumed run does; the vectors the plant
    returned before are not changed by the next period."""
    fast, arrays, modes = _fast_and_array_plants(config, drive, substeps)
    n = len(modes)
    rng = np.random.default_rng(15)
    for _ in range(300):
        q, i = rng.normal(size=n), rng.normal(size=n) * 3.0
        v = rng.normal(size=n) * rng.choice([1e-4, 1e-3, 1e-2, 1.0, 10.0], size=n)
        u = rng.normal(size=n) * 5.0
        _one_period_equal(fast, arrays, modes, (q, v, i), u)
    before = fast.q, fast.qdot, fast.current
    copies = [x.copy() for x in before]
    fast.advance()
    assert all(np.array_equal(a, b) for a, b in zip(before, copies))
    assert not np.array_equal(fast.q, copies[0])


FUSED_PROBE = """
import re
from plant_sim import kernels
kernels.entry_points()
fused = re.compile(r"\\b(v?fn?m(add|sub)\\w*|fml[as])\\b")
for name in kernels.entry_points():
    asm = "".join(getattr(kernels, name).inspect_asm().values())
    print(name, len(re.findall(r"\\bv?mul[sp]d\\b|\\bfmul\\b", asm)), len(fused.findall(asm)))
"""


@pytest.mark.system
def test_the_kernels_have_no_fused_multiply_add(tmp_path):
    """The kernels round every product before the sum, as numpy does: their machine code
    (compiled afresh in a child process with an empty numba cache, since a cached kernel has
    no assembly to show) has multiplications and no fused multiply-add (x86 ``vfmadd...``,
    AArch64 ``fmadd``/``fmla``), which LLVM would contract ``a * b + c`` into only under
    fastmath."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, "-c", FUSED_PROBE], env=env, cwd=root, timeout=120,
                         capture_output=True, text=True, check=True).stdout.split()
    counts = {out[k]: (int(out[k + 1]), int(out[k + 2])) for k in range(0, len(out), 3)}
    assert set(counts) == {"begin", "torque", "stage", "finish", "rk4_begin", "rk4_end"}, out
    assert all(mul > 0 and fused == 0 for mul, fused in counts.values()), counts


def test_the_compiled_period_takes_an_integer_current_limit(tmp_path):
    """A current limit written as an integer (``current_limit_a = 1`` in a TOML file) makes
    the drive's reference the int ``1`` at the limit: the compiled period converts it as the
    array form does (same state, to the bit)."""
    model = pendulum(tmp_path, coulomb_friction=0.2, viscous_friction=0.1)
    plants = []
    for _ in range(2):
        drive = Drive("hinge", DriveConfig("torque", watchdog_s=1e9, current_limit_a=1),
                      model.actuators[0])
        plants.append(PlantSimulator(model, [drive], 0.001, q0=[0.3], qdot0=[0.0]))
    fast, arrays = plants
    arrays._fast_period = None
    arrays._mech = arrays._rk4_step
    for c in range(50):
        for plant in plants:
            plant.apply_command(0, "torque", 5.0 if c % 2 else -5.0)
            assert type(plant.drives[0].current_reference()) is int  # counted: 2 a cycle
            plant.advance()
        assert np.array_equal(fast.q, arrays.q) and np.array_equal(fast.current, arrays.current)
    assert fast.drives[0].current_limited == arrays.drives[0].current_limited == 100
    assert fast.current[0] != 0.0


def test_the_compiled_period_takes_a_state_set_from_outside_of_any_dtype():
    """A state set from outside as integers runs as in the array form (to the bit); one of
    the wrong length is refused (it is never read past its end)."""
    fast, arrays, modes = _fast_and_array_plants("two_link.toml", "voltage", 1)
    for plant in (fast, arrays):
        plant.q, plant.qdot, plant.current = (np.array([1, -1]), np.array([0, 2]),
                                              np.array([3, 0]))
        for k, mode in enumerate(modes):
            plant.apply_command(k, mode, 2.0)
        plant.advance()
    for name in ("q", "qdot", "current"):
        assert np.array_equal(getattr(fast, name), getattr(arrays, name)), name
    assert fast.q.dtype == np.float64 and fast.q[0] != 1.0
    fast.q = np.zeros(1)
    with pytest.raises(ValueError, match="one value a joint"):
        fast.advance()


def test_numpys_tanh_is_exactly_one_from_the_saturation_on():
    """The kernels write +-1 for ``tanh(x)`` once ``|x| >= kernels.SATURATED`` and skip numpy's
    call: numpy's ``tanh`` gives exactly those values there, on this host's numpy."""
    x = np.concatenate([np.linspace(kernels.SATURATED, 4.0 * kernels.SATURATED, 1_000_001),
                        [np.nextafter(kernels.SATURATED, np.inf), 1e3, 1e300, np.inf]])
    assert np.all(np.tanh(x) == 1.0) and np.all(np.tanh(-x) == -1.0)


@pytest.mark.parametrize("config, drive", KINDS)
def test_the_compiled_period_at_the_edge_of_saturated_friction_equals_the_array_form(config,
                                                                                    drive):
    """Velocities just inside and just outside ``SATURATED v_eps`` (the kernel's +-1 for
    numpy's ``tanh`` on one side, numpy's call on the other): the period equals the array
    form's to the bit, and ``begin`` reports which side its first stage was on."""
    fast, arrays, modes = _fast_and_array_plants(config, drive, 1)
    n = len(modes)
    edge = kernels.SATURATED / fast.model.inv_coulomb_velocity
    rng = np.random.default_rng(17)
    for inside in (False, True):
        for _ in range(50):
            v = edge * (1.0 + rng.uniform(1e-12, 1e-3, size=n)) * rng.choice([-1.0, 1.0], n)
            if inside:
                v[rng.integers(n)] *= 1.0 - 2e-3
            q, i, u = rng.normal(size=n), rng.normal(size=n), rng.normal(size=n) * 5.0
            W = kernels.work_matrix(n)
            W[:] = fast._W
            at = W.ctypes.data
            assert kernels.begin(at, n, q.copy(), v.copy(), i.copy()) == (not inside)
            _one_period_equal(fast, arrays, modes, (q, v, i), u)
