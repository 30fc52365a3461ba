"""The controller interface: the base's defaults, and the two built-in laws conform to it."""

from dataclasses import dataclass

import pytest

from contract.controller import (
    ControllerContext,
    ControllerError,
    JointController,
    JointControllerBase,
    JointControllerPlugin,
)
from contract.messages import DriveCapabilities
from contract.settings import setting
from joint_agent.law import APACGains, APACJointController, PDGains, PDJointController


@dataclass(frozen=True)
class _Params:
    K: float = setting(2.0, exclusive_minimum=0.0, maximum=10.0)
    b: float = setting(1.0)


class _Law(JointControllerBase):
    name = "toy"
    Params = _Params
    live_params = ("K",)

    @classmethod
    def create(cls, ctx):
        law = cls()
        law.mode, law.params = ctx.mode, ctx.params
        return law

    def command(self, t, q, qdot, q_d, qdot_d, qddot_d, current=None, adapt=True):
        return -self.params.K * (q - q_d)


def _caps(kind="torque", h=None):
    return DriveCapabilities("j", kind, kind != "voltage", h is not None, h,
                             {"torque": "N m", "current": "A", "voltage": "V"}[kind], 10.0,
                             0.1, None)


def _ctx(params, mode="torque", h=None):
    return ControllerContext("j", mode, 0.001, _caps(mode, h), params, 0.5)


def test_a_plugin_of_the_base_conforms_and_takes_only_its_live_params_in_range():
    assert isinstance(_Law, JointControllerPlugin)
    law = _Law.create(_ctx(_Params()))
    assert isinstance(law, JointController)
    assert law.command(0, 1.0, 0, 0.5, 0, 0) == -1.0
    assert law.set_params(K=4).K == 4.0 and law.command(0, 1.0, 0, 0.5, 0, 0) == -2.0
    with pytest.raises(ControllerError, match="^b: not a live parameter of toy"):
        law.set_params(b=3.0)
    with pytest.raises(ControllerError, match=r"^K = 11\.0: must be a number > 0 and <= 10$"):
        law.set_params(K=11)
    assert law.params.K == 4.0  # a refused change leaves the law as it was
    assert law.compiled_cycle(None) is None and _Law.config_params(None) is None
    state = law.export_state()
    law.restore_state(state)
    with pytest.raises(ControllerError, match="^state controller = 'apac'"):
        law.restore_state({**state, "controller": "apac"})


def test_the_built_in_laws_are_plugins_built_from_a_context():
    for cls, params in ((APACJointController, APACGains()), (PDJointController, PDGains())):
        assert isinstance(cls, JointControllerPlugin)
        law = cls.create(_ctx(params, "current"))
        assert isinstance(law, JointController) and law.params is params
        assert law.live_params == ("K", "Lambda")
        law.set_params(K=150.0)
        assert law.params.K == 150.0
    # PD converts with the drive's h when the drive knows it, else the config's h^(0)
    assert PDJointController.create(_ctx(PDGains(), "current")).torque_constant_nominal == 0.5
    assert PDJointController.create(_ctx(PDGains(), "current", h=2.0)) \
        .torque_constant_nominal == 2.0
    # APAC adapts h in current mode (never given the drive's), takes it in voltage mode
    assert not APACJointController.create(_ctx(APACGains(), "current", h=2.0)) \
        .torque_constant_known
    v = APACJointController.create(_ctx(APACGains(), "voltage", h=2.0))
    assert v.torque_constant_known and v.torque_constant_estimate == 2.0
