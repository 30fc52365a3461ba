"""``apac tune CONFIG``: every joint's gains designed from the robot, its drive and the
control period (``docs/DESIGN.md``, "Gains designed"), written out as a config whose every
tuned value carries its reason.

The rule (:func:`design_joint`) is a pure function of a joint's facts (:class:`JointFacts`):
the inertia range ``d_kk`` along the reference (Pinocchio's CRBA), the reference's speed and
acceleration, the torque it needs (RNEA), the drive's velocity estimator and current loop, the
sensor noise and the control period. :func:`joint_facts` gathers them from a loaded config;
:func:`tuned_toml` writes the TOML; :func:`run` is the command.
"""

from __future__ import annotations

import json
import math
import os
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plant_sim.drive import Drive

SAMPLED = 0.25
"""Velocity loop times the control period: ``w_s Tc <= 0.25`` (the sampled loop's pole stays
within 25 % of continuous time; the zero-order hold's half-period delay costs 7 deg)."""
ESTIMATOR = 5.0
"""The velocity loop sits this many times below the velocity estimator (PLL) and the current
loop, whose lags it must not see."""
LATENCY = 0.2
"""Phase the measurement latency may cost at ``w_s`` [rad]: ``w_s <= 0.2 / latency``."""
ADAPT_DELTA = 0.3
"""The residual weights (Q_Delta) adapt at this fraction of the velocity loop's rate."""
ADAPT_DC = 0.02
"""The inertia and Coriolis weights (Q_D, Q_C) at this fraction (ideal velocity) ..."""
ADAPT_DC_PLL = 0.002
"""... and at this one behind a PLL, whose lag biases ``v' s`` (docs/DESIGN.md)."""
COUPLED = 2.0
"""The coupled loop ``rho(M^-1 K_eff)`` may be this many times faster than the slowest joint's
bound (the joint's own bound keeps a factor ESTIMATOR; the coupled mode a factor 2.5)."""
CURRENT_MARGIN = 2.0
"""Voltage mode: the armature current loop ``(R + K_v) / L`` this many times faster than the
velocity loop (the check warns below 1)."""
FIELDS = ("Lambda", "K", "Q_D", "Q_C", "Q_Delta", "rho", "boundary_layer", "K_v", "Q_u",
          "Q_h", "h_min", "h_max", "d_hat_min", "d_hat_max", "freeze_on_saturation")
"""The controller keys the rule sets (every other key of the config is kept)."""


@dataclass(frozen=True)
class JointFacts:
    """What the rule knows about one joint (SI units, joint side)."""

    name: str
    mode: str
    d_min: float
    d_max: float
    accel_rms: float
    speed_rms: float
    current_rms: float
    h: float
    R: float
    L: float
    Tc: float
    duration_s: float
    beta: int
    velocity_bandwidth: float = 0.0   # the PLL's w_v [rad/s]; 0: exact velocity
    current_bandwidth: float = math.inf  # the servo's omega_c [rad/s]
    latency_s: float = 0.0
    position_step: float = 0.0        # one encoder count at the joint [rad]; 0: exact
    current_limited: bool = False


Design = dict[str, tuple[Any, str]]
"""Key -> (value, why)."""


def _sig(x: float, n: int = 3) -> float:
    return float(f"{x:.{n}g}")


def velocity_loop(f: JointFacts) -> tuple[float, str]:
    """The velocity loop's bandwidth ``w_s = K / d_min + Lambda`` and what bounds it."""
    bounds = {f"sampled: w_s Tc <= {SAMPLED:g}": SAMPLED / f.Tc}
    if f.velocity_bandwidth:
        bounds[f"PLL: w_v / {ESTIMATOR:g}"] = f.velocity_bandwidth / ESTIMATOR
    if f.mode != "voltage" and math.isfinite(f.current_bandwidth):
        bounds[f"current loop: omega_c / {ESTIMATOR:g}"] = f.current_bandwidth / ESTIMATOR
    if f.latency_s:
        bounds[f"latency: {LATENCY:g} / latency_s"] = LATENCY / f.latency_s
    if f.mode == "voltage":
        bounds[f"armature: (R + K_v,max) / L / {CURRENT_MARGIN:g}"] = (
            (f.R + kv_max(f)) / f.L / CURRENT_MARGIN)
    name = min(bounds, key=lambda k: bounds[k])
    return bounds[name], name


def kv_max(f: JointFacts) -> float:
    """Half the largest ``K_v`` the sampled armature pole allows, ``R (1 + a) / (1 - a)``
    with ``a = exp(-R Tc / L)`` (``apac.sampled``)."""
    a = math.exp(-f.R * f.Tc / f.L)
    return 0.5 * f.R * (1.0 + a) / (1.0 - a)


def design_joint(f: JointFacts, coupling: float = 1.0) -> Design:
    """The gains of one joint by the rule of ``docs/DESIGN.md`` ("Gains designed");
    ``coupling`` (>= 1, :func:`coupling_factor`) divides the velocity loop's bandwidth so
    that the coupled loop of all joints stays within the bound."""
    w, bound = velocity_loop(f)
    if coupling > 1.0:
        w, bound = w / coupling, f"{bound}, / {coupling:.3g} for the coupling through M^-1"
    lam = 0.5 * w
    K = 0.5 * w * f.d_min
    K_eff = K + lam * f.d_min  # Eq. 15: -K s and d^ v' with d^ ~ d_kk
    phi2 = 0.5 * f.beta        # mean |phi|^2 of the Chebyshev basis
    out: Design = {
        "Lambda": (_sig(lam), f"w_s/2, w_s = {w:.4g} rad/s ({bound})"),
        "K": (_sig(K), f"d_min w_s/2, d_min = {f.d_min:.4g} kg m^2: K/d_min = Lambda"),
    }
    q_delta = ADAPT_DELTA * w * K_eff / phi2
    out["Q_Delta"] = (_sig(q_delta), f"residual learnt at {ADAPT_DELTA:g} w_s: "
                      f"{ADAPT_DELTA:g} w_s K_eff / (beta/2), K_eff = {K_eff:.3g}")
    frac = ADAPT_DC_PLL if f.velocity_bandwidth else ADAPT_DC
    why = "behind the PLL" if f.velocity_bandwidth else "exact velocity"
    q_d = frac * w * K_eff / (phi2 * max(f.accel_rms, 1e-3) ** 2)
    q_c = frac * w * K_eff / (phi2 * max(f.speed_rms, 1e-3) ** 2)
    out["Q_D"] = (_sig(q_d), f"d^ at {frac:g} w_s ({why}), q_d'' rms {f.accel_rms:.3g}")
    out["Q_C"] = (_sig(q_c), f"c^ at {frac:g} w_s ({why}), q_d' rms {f.speed_rms:.3g}")
    out["rho"] = (_sig(f.duration_s / K_eff),
                  "Gamma^ reaches K_eff b when |s| = b for the whole run: T / K_eff")
    b_noise = (2.0 * f.velocity_bandwidth + 0.5 * lam) * f.position_step
    b = max(b_noise, 1e-5 * lam)
    out["boundary_layer"] = (_sig(b), "one encoder count through the PLL" if b == b_noise
                             else "Lambda x 10 urad (exact sensors)")
    lo = CURRENT_MARGIN * w * f.L - f.R
    hi = kv_max(f)
    kv = min(hi, max(lo, 0.5 * hi))
    out["K_v"] = (_sig(kv), f"(R + K_v)/L >= {CURRENT_MARGIN:g} w_s needs {max(lo, 0.0):.3g}, "
                  f"the sampled armature pole < {2 * hi:.3g}: a quarter of that, or the need")
    out["Q_u"] = (_sig(kv * kv / (8.0 * f.L * f.beta)),
                  "current integrator of Eq. 32 damped (zeta = 2 at |phi|^2 = beta/2)")
    i_rms = max(f.current_rms, 1e-3)
    out["Q_h"] = (_sig(ADAPT_DELTA * w * K_eff / i_rms ** 2),
                  f"h^ at {ADAPT_DELTA:g} w_s, reference current rms {i_rms:.3g} A")
    out["h_min"] = (_sig(0.1 * f.h), "h/10 (the projection of Eq. 25)")
    out["h_max"] = (_sig(10.0 * f.h), "10 h")
    out["d_hat_min"] = (_sig(0.5 * f.d_min), "projection of d^: d_min/2 ...")
    out["d_hat_max"] = (_sig(1.5 * f.d_max), "... 1.5 d_max (CRBA along the reference)")
    out["freeze_on_saturation"] = (f.current_limited, "no adaptation at the current limit"
                                   if f.current_limited else "no current limit")
    return out


def coupling_factor(model, references, duration_s: float, facts: list[JointFacts]) -> float:
    """How much faster the coupled velocity loop is than the slowest joint's bound when each
    joint is designed alone: ``max over the reference of rho(M^-1 (K + Lambda d_kk)) /
    min_k w_s,k`` (>= 1; the loader's sampled-data figure). The joints see one another
    through ``M^-1``: a heavy joint carrying light ones (a biped's stance ankle) has an
    effective inertia ``1 / (M^-1)_kk`` well below ``d_kk``."""
    ws = np.array([velocity_loop(f)[0] for f in facts])
    d_min = np.array([f.d_min for f in facts])
    K, lam = 0.5 * ws * d_min, 0.5 * ws
    data = model.create_data()
    r = 0.0
    for t in np.linspace(0.0, duration_s, 41):
        q = np.array([ref.sample(float(t))[0] for ref in references])
        M = model.mass_matrix(data, q)
        K_eff = K + lam * np.diag(M)
        r = max(r, float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, np.diag(K_eff)))))))
    return max(1.0, r / (COUPLED * float(np.min(ws))))


def _reference_stats(refs, T: float, n: int = 401) -> tuple[np.ndarray, ...]:
    ts = np.linspace(0.0, T, n)
    s = np.array([[r.sample(float(t)) for r in refs] for t in ts])  # n x joints x 3
    return s[:, :, 0], s[:, :, 1], s[:, :, 2]


def joint_facts(cfg, model) -> list[JointFacts]:
    """The facts of every joint of a loaded config (:class:`JointFacts`)."""
    import pinocchio as pin

    from joint_agent.modes import select_mode

    from .sampled import inertia_range

    refs = [j.make_reference() for j in cfg.joints]
    d_min, d_max = inertia_range(model, refs, cfg.duration_s)
    q, v, a = _reference_stats(refs, cfg.duration_s)
    data = model.create_data()
    tau = np.array([pin.rnea(model.pin_model, data, q[i], v[i], a[i]) + model.friction_torque(v[i])
                    for i in range(len(q))])
    out = []
    for k, j in enumerate(cfg.joints):
        caps = Drive(j.name, j.drive, j.actuator).capabilities
        act, dr = j.actuator, j.drive
        out.append(JointFacts(
            name=j.name, mode=select_mode(j.mode, caps), d_min=float(d_min[k]),
            d_max=float(d_max[k]), accel_rms=float(np.sqrt(np.mean(a[:, k] ** 2))),
            speed_rms=float(np.sqrt(np.mean(v[:, k] ** 2))),
            current_rms=float(np.sqrt(np.mean(tau[:, k] ** 2))) / act.joint_torque_constant,
            h=act.joint_torque_constant, R=act.resistance, L=act.inductance,
            Tc=cfg.control_period_s, duration_s=cfg.duration_s, beta=j.apac.beta,
            velocity_bandwidth=dr.velocity_bandwidth_rad_s,
            current_bandwidth=2.0 * math.pi * dr.current_bandwidth_hz,
            latency_s=dr.latency_s,
            position_step=(2.0 * math.pi / (dr.encoder_cpr * act.gear_ratio)
                           if dr.encoder_cpr else 0.0),
            current_limited=bool(dr.current_limit_a or dr.torque_limit_nm)))
    return out


# -- the TOML ---------------------------------------------------------------------------------

_INLINE = ("trajectory", "actuator", "drive", "pd", "acceptance")


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")


def _table(name: str, table: dict, lines: list[str], inline: tuple[str, ...] = ()) -> None:
    subs = {k: v for k, v in table.items() if isinstance(v, dict) and k not in inline}
    flat = {k: v for k, v in table.items() if k not in subs}
    if flat or not subs:
        lines += ["", f"[{name}]"] + [f"{k} = {_value(v)}" for k, v in flat.items()]
    for k, v in subs.items():
        _table(f"{name}.{k}", v, lines)


def tuned_toml(raw: dict, designs: dict[str, Design], source: Path, dest_dir: Path,
               header: list[str]) -> str:
    """The config ``raw`` (the source's parsed TOML) with every joint's designed gains in its
    ``[joints.<j>.controller]`` table, one comment per value; the tuned keys leave the global
    ``[controller]`` and ``[pd]`` (APAC and PD share K and Lambda). The URDF path is made
    relative to ``dest_dir``."""
    lines = [f"# {h}" if h else "#" for h in header] + [f"schema = {raw.get('schema', 1)}"]
    robot = dict(raw["robot"])
    urdf = (source.parent / robot["urdf"]).resolve()
    robot["urdf"] = os.path.relpath(urdf, dest_dir.resolve())
    _table("robot", robot, lines)
    for name, table in raw.items():
        if name in ("schema", "robot", "joints"):
            continue
        drop = FIELDS if name == "controller" else ("K", "Lambda", "K_v") if name == "pd" else ()
        kept = {k: v for k, v in table.items() if k not in drop}
        if kept:
            _table(name, kept, lines)
    for jn, design in designs.items():
        jt = dict(raw.get("joints", {}).get(jn, {}))
        own = {k: v for k, v in jt.pop("controller", {}).items() if k not in FIELDS}
        if "pd" in jt:
            jt["pd"] = {k: v for k, v in jt["pd"].items() if k not in ("K", "Lambda", "K_v")}
            if not jt["pd"]:
                del jt["pd"]
        _table(f"joints.{jn}", jt, lines, inline=_INLINE)
        lines += ["", f"[joints.{jn}.controller]"]
        lines += [f"{k} = {_value(v)}" for k, v in own.items()]
        width = max(len(f"{k} = {_value(v)}") for k, (v, _) in design.items())
        lines += [f"{f'{k} = {_value(v)}':<{width}}  # {why}" for k, (v, why) in design.items()]
    return "\n".join(lines) + "\n"


MARKER = "# ---- gains designed by apac tune "
"""Where the appended gains begin in a tuned config that keeps its source's text."""


def _verbatim(raw: dict) -> bool:
    """Whether the source's text can be kept and the gains appended: no joint states gains
    of its own (a [joints.<j>.controller] table would be defined twice) and ``[pd]`` does not
    set K, Lambda or K_v (they would override the shared ones)."""
    joints = raw.get("joints", {})
    pd_gains = any(k in raw.get("pd", {}) for k in ("K", "Lambda", "K_v")) or any(
        any(k in jt.get("pd", {}) for k in ("K", "Lambda", "K_v")) for jt in joints.values())
    return not pd_gains and not any("controller" in jt for jt in joints.values())


def appended_toml(text: str, designs: dict[str, Design], source: Path, dest_dir: Path,
                  header: list[str]) -> str:
    """The source's ``text`` as written (its comments kept; an earlier tuning's part, from
    :data:`MARKER`, dropped) with each joint's ``[joints.<j>.controller]`` table appended,
    one comment per value. Joint tables override the global ``[controller]`` keys, so those
    stay as they were. A ``robot.urdf`` line is made relative to ``dest_dir``."""
    import re

    text = text.split(MARKER, 1)[0].rstrip() + "\n"
    if dest_dir.resolve() != source.parent.resolve():
        def urdf(m: re.Match) -> str:
            path = (source.parent / m.group(2)).resolve()
            return f'{m.group(1)}"{os.path.relpath(path, dest_dir.resolve())}"'
        text = re.sub(r'(?m)^(urdf\s*=\s*)"([^"]*)"', urdf, text, count=1)
    lines = ["", MARKER + "-" * max(0, 95 - len(MARKER))] + [f"# {h}" if h else "#"
                                                            for h in header]
    for jn, design in designs.items():
        lines += ["", f"[joints.{jn}.controller]"]
        width = max(len(f"{k} = {_value(v)}") for k, (v, _) in design.items())
        lines += [f"{f'{k} = {_value(v)}':<{width}}  # {why}" for k, (v, why) in design.items()]
    return text + "\n".join(lines) + "\n"


def tune(path: Path, write: Path | None = None,
         drive_profile: str | None = None) -> tuple[str, list[JointFacts]]:
    """The tuned TOML of the config at ``path`` (for ``write``'s folder, else the source's)
    and the facts it was designed from; ``drive_profile`` designs for that profile and
    writes it into ``[drive]``."""
    from .build import build_model
    from .config import load_config
    from .config.loader import read_toml

    cfg = load_config(path, drive_profile=drive_profile)
    model = build_model(cfg)
    facts = joint_facts(cfg, model)
    c = coupling_factor(model, [j.make_reference() for j in cfg.joints], cfg.duration_s, facts)
    designs = {f.name: design_joint(f, c) for f in facts}
    header = [f"{cfg.robot}: gains designed by `apac tune {path.name}` (docs/DESIGN.md,",
              '"Gains designed"): every [joints.<j>.controller] value below is the rule\'s,',
              "with its reason; APAC and PD share K and Lambda. Everything else is the source's."]
    for f in facts:
        header.append(f"{f.name}: {f.mode} mode, d_kk {f.d_min:.3g}-{f.d_max:.3g} kg m^2, "
                      f"PLL {f.velocity_bandwidth:g} rad/s, Tc {f.Tc:g} s")
    dest = (write.parent if write else path.parent)
    raw = read_toml(path, "config")
    text = path.read_text()
    if drive_profile is None and _verbatim(tomllib.loads(text.split(MARKER, 1)[0])):
        return appended_toml(text, designs, path, dest, header), facts
    if drive_profile is not None:
        raw["drive"] = {**raw.get("drive", {}), "profile": drive_profile}
    return tuned_toml(raw, designs, path, dest, header), facts


def run(config: str, write: str | None, drive_profile: str | None = None) -> int:
    """The ``apac tune`` command: print the tuned TOML, or write it to ``write``."""
    out = Path(write) if write else None
    text, _ = tune(Path(config), out, drive_profile)
    if out is None:
        print(text, end="")
    else:
        from .config import ConfigError

        try:
            out.write_text(text)
        except OSError as exc:
            raise ConfigError(f"--write {str(out)!r}: {exc.strerror}") from None
        print(f"wrote {out}")
    return 0
