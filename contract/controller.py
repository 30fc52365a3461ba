"""The controller interface: what a joint's control law is to the rest of the system.

A law is a plug-in. The project's own two (APAC and the PD baseline, ``joint_agent.law``)
are loaded exactly as a user's is: by a name of the entry-point group ``apac.controllers``
or by ``module:Class`` (``apac.controllers``). Nothing else in the agent knows which law it
runs: the agent core calls :meth:`JointController.command` once a cycle, a checkpoint calls
:meth:`~JointController.export_state` / :meth:`~JointController.restore_state`, a live
change calls :meth:`~JointController.set_params`, and a law that has a compiled usual cycle
offers it through :meth:`~JointController.compiled_cycle`.

Two things are declared here:

- :class:`JointControllerPlugin`: the class a name loads. It states its parameters (a frozen
  dataclass whose fields are declared with :func:`contract.settings.setting`: the loader
  validates ``[controller.params]`` against it, unknown keys and out-of-range values one line,
  exit 2), the modes it can command, its live-settable parameters, and builds one joint's
  law from a :class:`ControllerContext`.
- :class:`JointController`: one joint's law, an object without I/O or clock.

:class:`JointControllerBase` gives the optional members their defaults (no compiled cycle,
no live parameters, no adaptive state, parameters from ``[controller.params]``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol, runtime_checkable

from .errors import InputError
from .messages import DriveCapabilities
from .settings import check_ranges
from .vocabulary import MODES

__all__ = ["ControllerContext", "ControllerError", "JointController", "JointControllerBase",
           "JointControllerPlugin"]


class ControllerError(InputError):
    """A controller parameter or restored state is invalid (one-line message, exit 2)."""


@dataclass(frozen=True)
class ControllerContext:
    """What one joint's law is built with: the joint, what its drive can do, the mode it
    commands, the period, and its parameters.

    Attributes
    ----------
    joint : str
        The joint's name.
    mode : {"torque", "current", "voltage"}
        What the law commands (selected from the drive's capabilities before the run): the
        command is a joint torque [N m], an armature current [A] or a voltage [V].
    control_period_s : float
        ``Tc``: the law is called once per period, at ``t = cycle * Tc``.
    capabilities : DriveCapabilities
        The drive's answer to the agent's query: its modes, its command limit, its torque
        constant when it knows it, whether it measures the current.
    params : object
        The plug-in's parameters for this joint (an instance of its ``Params``), validated.
    torque_constant_initial : float
        The config's prior of the joint torque constant ``h = N K_t`` (``h^(0)``): a law
        that converts a torque into a current and has no better value may use it.
    """

    joint: str
    mode: str
    control_period_s: float
    capabilities: DriveCapabilities
    params: Any
    torque_constant_initial: float = 1.0

    @property
    def torque_constant(self) -> float | None:
        """The drive's torque constant when the drive knows it (None otherwise)."""
        caps = self.capabilities
        return caps.torque_constant if caps.torque_constant_known else None


@runtime_checkable
class JointController(Protocol):
    """One joint's control law (built by :meth:`JointControllerPlugin.create`).

    Attributes
    ----------
    mode : str
        The mode it commands (the context's).
    params : object
        Its parameters as they are now (live changes included).
    live_params : tuple of str
        The parameters :meth:`set_params` takes while the run goes on.
    """

    mode: str
    live_params: tuple[str, ...]

    @property
    def params(self) -> Any: ...

    def command(self, t: float, q: float, qdot: float, q_d: float, qdot_d: float,
                qddot_d: float, current: float | None = None, adapt: bool = True) -> float:
        """The command of one period, in the mode's unit.

        Parameters
        ----------
        t : float
            ``cycle * Tc`` [s].
        q, qdot : float
            The joint's measured position [rad or m] and velocity.
        q_d, qdot_d, qddot_d : float
            The joint's reference at ``t``.
        current : float or None
            The measured armature current [A]; None where the drive has no sensor (it is
            always given in voltage mode).
        adapt : bool
            False on a cycle whose measurements do not answer the law's last command (the
            drive faulted or held an older command): an adaptive law keeps its state.
        """
        ...

    def export_state(self) -> dict:
        """The law's state as plain Python values (msgpack-able, exact floats)."""
        ...

    def restore_state(self, state: dict) -> None:
        """Restore a state of :meth:`export_state` (checked; ControllerError if not this
        law's)."""
        ...

    def set_params(self, **changes: float) -> Any:
        """Take new values of live parameters between two cycles (ControllerError for a
        name not in :attr:`live_params` or a value outside its declared range)."""
        ...

    def compiled_cycle(self, core: Any) -> Any:
        """The agent's usual cycle in one compiled call for ``core`` (an object with
        ``prepare(cycle)`` and ``step(payload) -> int``, see ``joint_agent.hot``), or None:
        the agent then calls :meth:`command` every cycle."""
        ...


@runtime_checkable
class JointControllerPlugin(Protocol):
    """The class a controller name loads (an entry point of ``apac.controllers`` or
    ``module:Class``).

    Attributes
    ----------
    name : str
        The law's name (metrics, telemetry, checkpoints).
    Params : type
        A frozen dataclass, fields declared with :func:`contract.settings.setting`.
    modes : tuple of str
        The modes it can command; a joint whose drive is set for another one is refused
        before the run (one line, exit 2).
    live_params : tuple of str
        The parameters (fields of ``Params``) a live run may change (``--live``,
        ``--params-from``); empty: none.
    """

    name: ClassVar[str]
    Params: ClassVar[type]
    modes: ClassVar[tuple[str, ...]]
    live_params: ClassVar[tuple[str, ...]]

    @classmethod
    def create(cls, ctx: ControllerContext) -> JointController:
        """One joint's law."""
        ...

    @classmethod
    def config_params(cls, joint: Any) -> Any | None:
        """The parameters a run configuration states for this law in tables of its own
        (APAC's ``[controller]``, PD's ``[pd]``), or None: they are ``[controller.params]``
        (with ``[joints.<j>.controller.params]`` over it)."""
        ...


class JointControllerBase:
    """Defaults of the optional members of :class:`JointController` and
    :class:`JointControllerPlugin`; a plug-in may subclass it, or state every member itself.

    A subclass sets ``name``, ``Params`` and ``modes``, implements ``create`` (usually
    ``cls(ctx)``) and ``command``, and keeps its parameters in ``self.params``.
    """

    name: ClassVar[str] = ""
    Params: ClassVar[type]
    modes: ClassVar[tuple[str, ...]] = MODES
    live_params: tuple[str, ...] = ()
    mode: str = "torque"
    params: Any = None

    @classmethod
    def config_params(cls, joint: Any) -> Any | None:
        """None: the parameters are the ``[controller.params]`` table."""
        return None

    def export_state(self) -> dict:
        """No adaptive state: the law's name and mode (checked on restore)."""
        return {"controller": self.name, "mode": self.mode}

    def restore_state(self, state: dict) -> None:
        """Check that ``state`` is this law's, in this mode (there is nothing else)."""
        if state.get("controller") != self.name or state.get("mode") != self.mode:
            raise ControllerError(f"state controller = {state.get('controller')!r}, mode = "
                                  f"{state.get('mode')!r}: expected {self.name!r} in "
                                  f"{self.mode!r}")

    def set_params(self, **changes: float) -> Any:
        """Replace live parameters (checked against their declared ranges); the new
        ``params``."""
        for key in changes:
            if key not in self.live_params:
                allowed = ", ".join(self.live_params) or "none"
                raise ControllerError(f"{key}: not a live parameter of {self.name} "
                                      f"(live: {allowed})")
        new = dataclasses.replace(self.params, **{k: float(v) for k, v in changes.items()})
        check_ranges(new, ControllerError)
        self.params = new
        return new

    def compiled_cycle(self, core: Any) -> Any:
        """None: no compiled usual cycle."""
        return None
