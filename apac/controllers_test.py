"""Loading controller plug-ins: by entry point or module:Class, with their parameters."""

import sys
import textwrap

import pytest

from apac.config import ConfigError, load_config
from apac.controllers import available, live_values, load_plugin, resolve_params
from joint_agent.law import APACJointController, PDJointController
from tests.conftest import CONFIGS, config_variant

PLUGIN = textwrap.dedent('''
    from dataclasses import dataclass
    from contract.controller import JointControllerBase
    from contract.settings import setting

    @dataclass(frozen=True)
    class P:
        K: float = setting(3.0, exclusive_minimum=0.0)
        eta: float = setting(1.0, minimum=0.0, maximum=5.0)

    class Toy(JointControllerBase):
        name = "toy"
        Params = P
        modes = ("torque",)
        live_params = ("eta",)

        @classmethod
        def create(cls, ctx):
            law = cls()
            law.mode, law.params = ctx.mode, ctx.params
            return law

        def command(self, t, q, qdot, q_d, qdot_d, qddot_d, current=None, adapt=True):
            return -self.params.K * (q - q_d)

    class NotOne:
        pass
''')


@pytest.fixture
def toy(tmp_path, monkeypatch):
    (tmp_path / "toy_law.py").write_text(PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield "toy_law:Toy"
    sys.modules.pop("toy_law", None)
    load_plugin.cache_clear()


def test_the_built_ins_are_entries_of_the_group():
    import tomllib
    from pathlib import Path

    from apac.controllers import _OWN

    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert pyproject["project"]["entry-points"]["apac.controllers"] == _OWN
    assert available()["apac"] == "joint_agent.law:APACJointController"
    assert load_plugin("apac") is APACJointController and load_plugin("pd") is PDJointController


@pytest.mark.parametrize(("spec", "why"), [
    ("nope", "not an installed controller; installed: apac, pd"),
    ("no_such_module_x:C", "cannot import 'no_such_module_x'"),
    ("toy_law:Missing", "module 'toy_law' has no 'Missing'"),
    ("toy_law:NotOne", "is not a controller plug-in (missing name, Params"),
    (":C", "must be a name or module:Class"),
])
def test_a_name_that_is_not_a_plugin_is_one_line(toy, spec, why):
    with pytest.raises(ConfigError) as e:
        load_plugin(spec)
    assert why in str(e.value) and "\n" not in str(e.value)


def test_params_come_from_the_tables_and_are_checked_by_the_plugins_dataclass(toy, tmp_path):
    cfg = config_variant(tmp_path, "two_link.toml", append=textwrap.dedent('''
        [controller.params]
        K = 7
        [joints.joint2.controller.params]
        eta = 2.5
    '''))
    c = load_config(cfg, controller=toy)
    assert c.controller == toy
    p1, p2 = (resolve_params(toy, j) for j in c.joints)
    assert (p1.K, p1.eta, p2.K, p2.eta) == (7.0, 1.0, 7.0, 2.5)
    assert live_values(toy, c.joints) == [{"eta": 1.0}, {"eta": 2.5}]
    assert live_values("pd", c.joints)[0] == {"K": 100.0, "Lambda": 75.0}
    # the built-ins read their own tables: [controller.params] is the plug-in's
    assert resolve_params("apac", c.joints[0]) is c.joints[0].apac


@pytest.mark.parametrize(("table", "why"), [
    ("rho = 1", "joints.joint1.controller.params.rho: unknown key; allowed: K, eta"),
    ("eta = 6", "joints.joint1.controller.params.eta = 6.0: must be a number >= 0 and <= 5"),
    ("K = 'x'", "joints.joint1.controller.params.K = 'x': must be a number > 0"),
])
def test_a_bad_parameter_is_refused_at_load_in_one_line(toy, tmp_path, table, why):
    cfg = config_variant(tmp_path, "two_link.toml", append=f"\n[controller.params]\n{table}\n")
    with pytest.raises(ConfigError) as e:
        load_config(cfg, controller=toy)
    assert str(e.value) == why


def test_the_toml_names_the_plugin_and_the_flag_overrides_it(toy, tmp_path):
    cfg = config_variant(tmp_path, "two_link.toml",
                         replacements=(("[controller]", f'[controller]\nplugin = "{toy}"'),))
    assert load_config(cfg).controller == toy
    assert load_config(cfg, controller="pd").controller == "pd"
    assert load_config(CONFIGS / "two_link.toml").controller == "apac"


def test_a_mode_the_plugin_cannot_command_is_refused_before_the_run(toy, tmp_path):
    from apac.build import build_agent_core
    from plant_sim.drive import Drive

    c = load_config(CONFIGS / "two_link.toml", controller=toy, drive_kind="voltage")
    j = c.joints[0]
    caps = Drive(j.name, j.drive, j.actuator).capabilities
    with pytest.raises(ConfigError, match=r"^joints\.joint1: controller 'toy_law:Toy' cannot "
                                          r"command voltage mode \(it commands torque\)"):
        build_agent_core(c, j, toy, caps)
    core = build_agent_core(c, j, "pd", caps)  # the built-ins command every mode
    assert core.mode == "voltage" and core.compiled_step() is None


def test_apac_offers_its_compiled_cycle_through_the_interface():
    from apac.build import build_agent_core
    from plant_sim.drive import Drive

    c = load_config(CONFIGS / "two_link.toml")
    j = c.joints[0]
    core = build_agent_core(c, j, "apac", Drive(j.name, j.drive, j.actuator).capabilities)
    assert type(core.compiled_step()).__name__ == "HotCycle"


def test_the_campaign_axis_takes_plugins_and_refuses_a_name_in_one_line(toy, tmp_path):
    from apac.campaign import load_campaign

    camp = tmp_path / "c.toml"
    text = ('[campaign]\nname = "x"\nrobots = ["r.toml"]\ncontrollers = ["apac", "{}"]\n'
            'drives = ["torque"]\nprofiles = ["ideal"]\nseeds = [1]\n'
            'perturbations = ["nominal"]\nduration_s = 1.0\n')
    camp.write_text(text.format(toy))
    assert load_campaign(camp).controllers == ("apac", toy)
    camp.write_text(text.format("nope"))
    with pytest.raises(ConfigError, match=r"^campaign\.controllers: --controller = 'nope': "
                                          "not an installed controller"):
        load_campaign(camp)


def test_params_from_needs_a_law_with_live_parameters(toy, tmp_path, capsys):
    from apac.cli import main

    (tmp_path / "toy_nolive.py").write_text(PLUGIN.replace('live_params = ("eta",)',
                                                           'live_params = ()'))
    changes = tmp_path / "p.json"
    changes.write_text('{"param_changes": []}')
    rc = main(["run", str(CONFIGS / "two_link.toml"), "--transport", "inproc",
               "--controller", "toy_nolive:Toy", "--params-from", str(changes),
               "--out", str(tmp_path / "o")])
    sys.modules.pop("toy_nolive", None)
    assert rc == 2
    assert capsys.readouterr().err == ("apac: error: --params-from: controller "
                                       "'toy_nolive:Toy' has no live parameters\n")


def test_a_law_without_the_interfaces_members_is_refused_in_one_line(tmp_path, monkeypatch):
    from apac.controllers import build_law
    from plant_sim.drive import Drive

    (tmp_path / "bare_law.py").write_text(PLUGIN.replace(
        "class Toy(JointControllerBase):",
        "class Toy:\n    config_params = classmethod(lambda cls, joint: None)"))
    monkeypatch.syspath_prepend(str(tmp_path))
    c = load_config(CONFIGS / "two_link.toml", controller="bare_law:Toy")
    j = c.joints[0]
    with pytest.raises(ConfigError, match=r"^--controller = 'bare_law:Toy': Toy from create\(\) "
                                          r"is not a JointController \(missing export_state, "
                                          r"restore_state, set_params, compiled_cycle;"):
        build_law("bare_law:Toy", j, "torque", c.control_period_s,
                  Drive(j.name, j.drive, j.actuator).capabilities)
    sys.modules.pop("bare_law", None)
    load_plugin.cache_clear()
