"""``docs/config.md``, the reference of the configuration keys, generated from the schema
(``python -m apac.config`` rewrites it)."""

from __future__ import annotations

from pathlib import Path

from .schema import Field
from .sections import (
    ACCEPTANCE,
    ACTUATOR,
    AGENT,
    CONTROLLER,
    DRIVE,
    FAULTS,
    PD,
    ROBOT,
    SIMULATION,
    TELEMETRY,
    TRANSPORT,
    TRANSPORT_CAN,
    ZENOH,
)

DOC_PATH = Path(__file__).resolve().parents[2] / "docs" / "config.md"
"""Where the generated reference is committed."""

SECTIONS = (
    ("robot", ROBOT, "The robot."),
    ("simulation", SIMULATION, "Time and the plant integrator."),
    ("controller", CONTROLLER, "APAC gains: defaults for every joint (`joints.<name>.controller`"
                               " overrides them per joint)."),
    ("pd", PD, "The PD baseline: each gain defaults to the `[controller]` value."),
    ("actuator", ACTUATOR, "Motor, gear and friction: defaults for every joint."),
    ("drive", DRIVE, "The emulated drive: defaults for every joint."),
    ("agent", AGENT, "Every joint agent."),
    ("telemetry", TELEMETRY, "The MCAP recorder."),
    ("acceptance", ACCEPTANCE, "The verdict of a run: every joint's error bound "
                               "(`joints.<name>.acceptance` overrides it per joint)."),
    ("transport", {k: v for k, v in TRANSPORT.items() if v.kind != "table"},
     "Timing of distributed runs."),
    ("transport.zenoh", ZENOH, "Zenoh (endpoints come from the command line)."),
    ("transport.can", TRANSPORT_CAN, "CAN (`--can-interface`, `--can-channel` and "
                                     "`--can-allow-overload` override it for one run)."),
    ("transport.faults", FAULTS, "Fault policy, and loss / delay injection."),
)


def _default_text(f: Field) -> str:
    if f.default is None:
        return "(none)" if f.optional else "(required)"
    if isinstance(f.default, bool):
        return "true" if f.default else "false"
    if isinstance(f.default, str):
        return f'"{f.default}"'
    if isinstance(f.default, tuple):
        return "[" + ", ".join(f"{x:g}" for x in f.default) + "]"
    return f"{f.default:g}" if isinstance(f.default, float) else str(f.default)


def schema_markdown() -> str:
    """``docs/config.md``: every key of a run configuration with its default, its allowed
    values and one line, generated from the schema (``python -m apac.config`` rewrites it;
    a test fails when the committed file is stale)."""
    lines = ["# Configuration keys", "",
             "Generated from the schema by `python -m apac.config` (do not edit by hand). A "
             "key outside this list, a wrong type or a value outside its range ends the "
             "program with one line naming the key and what is allowed (exit code 2).", "",
             "Per joint, `[joints.<URDF joint name>]` takes `trajectory = {kind = ...}` "
             "(cosine: amplitude_deg, frequency_hz, offset_deg, phase_deg; quintic: start_deg, "
             "end_deg, duration_s, start_time_s; periodic_spline: points_deg, period_s, "
             "start_time_s; a prismatic joint takes its positions in metres instead: "
             "amplitude_m, offset_m, start_m, end_m, points_m, and a `*_deg` position key "
             "on it, or a `*_m` one on a revolute joint, is an error), `mode`, and "
             "`controller`, `pd`, `actuator`, `drive`, "
             "`acceptance` tables that override the sections below for that joint.", ""]
    for name, schema, text in SECTIONS:
        lines += [f"## [{name}]", "", text, "", "| key | default | allowed | meaning |",
                  "|---|---|---|---|"]
        for key, f in schema.items():
            lines.append(f"| `{key}` | {_default_text(f)} | {f.describe()} | {f.doc} |")
        lines.append("")
    return "\n".join(lines)



def main() -> None:
    """Rewrite ``docs/config.md`` from the schema."""
    DOC_PATH.write_text(schema_markdown())
    print(f"wrote {DOC_PATH}")
