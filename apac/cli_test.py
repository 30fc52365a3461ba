"""The ``apac`` command line: help texts and defaults, --version, refused options, the default
output folders, and what the supervisor passes to its children."""

from __future__ import annotations

import argparse
from importlib.metadata import version
from pathlib import Path

import pytest

from apac.cli import default_out, main, make_parser, options
from apac.runtime.options import Options


def _subparsers(ap: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_option_has_help_and_states_its_default():
    ap = make_parser()
    assert "The ``apac`` command" not in (ap.description or "")
    assert "one process per joint agent" in ap.format_help()
    for name, sub in _subparsers(ap).items():
        text = " ".join(sub.format_help().split())
        for a in sub._actions:
            if a.help == argparse.SUPPRESS or isinstance(a, argparse._HelpAction):
                continue
            assert a.help, (name, a.dest)
            flag = a.nargs == 0  # store_true: off unless given
            if a.option_strings and not flag and not a.required:
                shown = sub._get_formatter()._get_help_string(a) or ""
                assert "default" in shown, (name, a.option_strings, shown)
        assert "(default: lockstep)" in text or name not in ("run", "plant")
        assert name not in ("run", "agent") or "(default: apac)" in text


def test_version_is_the_package_metadata(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"apac {version('apac-bus')}"


@pytest.mark.parametrize(("argv", "why"), [
    (["compare", "c.toml", "--controller", "pd"], "compare runs both APAC and PD"),
    (["plant", "c.toml", "--mode", "torque"], "unrecognized arguments: --mode"),
    (["agent", "c.toml", "--joint", "j", "--no-progress"], "unrecognized arguments"),
])
def test_meaningless_options_are_refused(capsys, argv, why):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert why in capsys.readouterr().err


def test_what_the_supervisor_passes_is_accepted_by_each_child():
    opts = Options(Path("c.toml"), controller="pd", drive="voltage", mode="voltage",
                   duration_s=1.5, control_period_s=0.001, zenoh_config="client.json5")
    ap = make_parser()
    plant = options(ap.parse_args(["plant", "c.toml", "--no-plots", "--no-summary",
                                   *opts.child_argv("plant")]))
    agent = options(ap.parse_args(["agent", "c.toml", "--joint", "j",
                                   *opts.child_argv("agent")]))
    for child in (plant, agent):
        assert (child.drive, child.duration_s, child.control_period_s, child.zenoh_config) \
            == ("voltage", 1.5, 0.001, "client.json5")
    assert (agent.controller, agent.mode) == ("pd", "voltage")
    assert (plant.controller, plant.mode) == ("pd", None)  # the plant: the law's live params
    assert not plant.plots and not plant.summary


def _out(*argv: str) -> Path:
    cmd = argv[0]
    opts = options(make_parser().parse_args([cmd, "c.toml", *argv[1:]]))
    parts = {"run": (opts.controller or "apac", opts.transport), "compare": ("compare",),
             "plant": ("plant", opts.transport)}[cmd]
    return default_out("two_link", opts, *parts)


def test_default_folders_are_unique_per_variant():
    assert _out("run") == Path("runs/two_link-apac-zenoh")  # the main job keeps its name
    assert _out("run", "--transport", "inproc") == Path("runs/two_link-apac-inproc")
    variants = [("run",), ("run", "--drive", "voltage"), ("run", "--mode", "current"),
                ("run", "--drive", "torque", "--mode", "current"), ("run", "--clock", "realtime"),
                ("run", "--duration", "1"), ("run", "--control-period", "0.001"),
                ("run", "--controller", "pd"), ("compare",), ("compare", "--drive", "current"),
                ("plant",), ("plant", "--clock", "realtime")]
    folders = [_out(*v) for v in variants]
    assert len(set(folders)) == len(folders), folders
    assert _out("run", "--drive", "voltage") == Path("runs/two_link-apac-zenoh-drive_voltage")
    assert _out("run", "--out", "x") != Path("x")  # --out is taken as given by cmd_run


def test_live_defaults_to_port_8765_and_has_its_own_folder():
    from apac.cli import default_out, make_parser, options

    def opts(*extra):
        return options(make_parser().parse_args(
            ["run", "configs/two_link.toml", "--transport", "inproc", *extra]))

    assert opts().live_port is None and opts().params_from is None
    assert opts("--live").live_port == 8765
    assert opts("--live", "0").live_port == 0
    o = opts("--live", "9000")
    assert o.live_port == 9000
    assert default_out("two_link", o, o.controller or "apac", o.transport).name == \
        "two_link-apac-inproc-live"
    p = opts("--params-from", "m.json")
    assert default_out("two_link", p, p.controller or "apac", p.transport).name == \
        "two_link-apac-inproc-params"
    assert default_out("two_link", opts(), "apac", "inproc").name == "two_link-apac-inproc"
