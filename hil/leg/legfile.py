"""The leg file: a lab's own leg as TOML, on top of the nominal ``hil.leg.params.LEG``.

Its tables and keys are the fields of the dataclasses of :mod:`hil.leg.params`, in SI units::

    [hdu]
    A0 = 2.4e-6          # m², the valve's rated area
    p_s = 9.0e6          # Pa
    [friction]           # the LuGre set
    F_c = 50.0
    [oil]
    nu = 6e-5            # m²/s
    [masses]
    m = [6.0, 2.4, 0.7]  # kg, hip, knee, ankle link
    [lines.hose]         # a Pipe: d, length, zeta, lam_C (also lines.passage1, lines.passage2)
    length = 3.0

Any subset; every field left out keeps its nominal value. Data flows one way: file → checked mapping → frozen
:class:`~hil.leg.params.Leg`; the file's digest is that Leg's :meth:`~hil.leg.params.Leg.digest`, the provenance
that labels, model files and logs carry. Every problem (an unknown table or key, a wrong type, a value no leg can
have) is one :class:`LegFileError` line naming the file, the key and what to do; the CLIs print it and exit 2.
:func:`leg_to_toml` writes only what differs from nominal, so a written file loads back to the same digest.
docs/leg-file.md is the format's reference.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from hil.atomic_file import atomic_write
from hil.leg.params import LEG, Leg, Pipe

TABLES = ("geometry", "limits", "hdu", "friction", "oil", "masses", "lines")
_ANGLES = ("HGD", "BOG", "OGC", "GHE", "IHF", "beta")


class LegFileError(ValueError):
    """A leg file problem, phrased for the operator (one line; the CLIs exit with status 2)."""


# --- what a value may be: each rule returns None when it holds, or what is allowed -----------------------------------

Rule = Callable[[float], str | None]


def _above(lo: float, unit: str) -> Rule:
    return lambda v: None if v > lo else f"a number > {lo:g} {unit}".rstrip()


def _at_least(lo: float, unit: str) -> Rule:
    return lambda v: None if v >= lo else f"a number ≥ {lo:g} {unit}".rstrip()


def _within(lo: float, hi: float, unit: str, lo_open: bool = False) -> Rule:
    def rule(v: float) -> str | None:
        ok = (v > lo if lo_open else v >= lo) and v <= hi
        return None if ok else f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}] {unit}".rstrip()
    return rule


_LENGTH, _ANGLE = _above(0.0, "m"), _within(-math.pi, math.pi, "rad (radians, not degrees)")
_RULES: dict[str, dict[str, Rule]] = {
    "geometry": {**{k: _LENGTH for k in ("l1", "l2", "l3", "OA", "OB", "GC", "GD", "HE", "HF")},
                 **{k: _ANGLE for k in _ANGLES}},
    "limits": {"L0": _LENGTH, "stroke": _LENGTH, "v_max": _above(0.0, "m/s"), "a_max": _above(0.0, "m/s²"),
               "theta_min": _ANGLE, "theta_max": _ANGLE},
    "hdu": {"K_xv": _above(0.0, "m/V"), "C_ip": _at_least(0.0, "m³/(s·Pa)"), "C_ep": _at_least(0.0, "m³/(s·Pa)"),
            "A1": _above(0.0, "m²"), "A2": _above(0.0, "m²"), "V_g1": _above(0.0, "m³"), "V_g2": _above(0.0, "m³"),
            "m_t": _above(0.0, "kg"), "beta_e": _above(0.0, "Pa"), "K": _at_least(0.0, "N/m"),
            "B_p": _at_least(0.0, "N·s/m"), "p_s": _above(0.0, "Pa"), "p_0": _at_least(0.0, "Pa"),
            "u_max": _above(0.0, "V"), "C_q": _within(0.0, 1.0, "", lo_open=True),
            "throttle_index": _above(0.0, ""), "A0": _above(0.0, "m²"), "valve_bandwidth": _above(0.0, "rad/s"),
            "V_d1": _at_least(0.0, "m³"), "V_d2": _at_least(0.0, "m³"), "k_stop": _at_least(0.0, "N/m"),
            "c_stop": _at_least(0.0, "N·s/m"), "p_max": _above(0.0, "Pa")},
    "friction": {"v_s": _above(0.0, "m/s"), "F_c": _at_least(0.0, "N"), "F_s": _at_least(0.0, "N"),
                 "sigma0": _above(0.0, "N/m"), "sigma1": _at_least(0.0, "N·s/m"),
                 "sigma2": _at_least(0.0, "N·s/m")},
    "oil": {"rho": _above(0.0, "kg/m³"), "nu": _above(0.0, "m²/s")},
    "masses": {"m": _above(0.0, "kg"), "c": _within(0.0, 1.0, "(fraction of the link's length)")},
    "pipe": {"d": _above(0.0, "m"), "length": _above(0.0, "m"), "zeta": _at_least(0.0, ""),
             "lam_C": _above(0.0, "")},
}


def _known(name: str, key: str, known: list[str], what: str) -> str:
    close = difflib.get_close_matches(key, known, n=1)
    hint = f"; did you mean {close[0]}?" if close else ""
    return f"{name}: unknown {what}{hint} (known: {', '.join(known)})"


def _number(where: str, v: Any, rule: Rule, nominal: float) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        problem = "a finite number"
    else:
        problem = rule(float(v))
        if problem is None:
            return float(v)
    raise LegFileError(f"{where} = {v!r}: expected {problem}; fix it or leave it out for the nominal {nominal!r}")


def _value(where: str, v: Any, rule: Rule, nominal: Any) -> Any:
    if isinstance(nominal, tuple):
        if not isinstance(v, list) or len(v) != len(nominal):
            raise LegFileError(f"{where} = {v!r}: expected a list of {len(nominal)} numbers (hip, knee, ankle); "
                               f"fix it or leave it out for the nominal {list(nominal)!r}")
        return tuple(_number(f"{where}[{i}]", c, rule, n) for i, (c, n) in enumerate(zip(v, nominal, strict=True)))
    return _number(where, v, rule, nominal)


def _fields(where: str, table: Any, nominal: Any, rules: Mapping[str, Rule]) -> dict[str, Any]:
    """The checked values of ``table`` for the dataclass instance ``nominal`` (its keys only)."""
    if not isinstance(table, dict):
        raise LegFileError(f"{where} = {table!r}: expected a table of parameters, e.g. [{where.split(': ')[-1]}]")
    names = [f.name for f in dataclasses.fields(nominal)]
    out: dict[str, Any] = {}
    for key, v in table.items():
        if key not in names:
            raise LegFileError(_known(f"{where}.{key}", key, names, "parameter"))
        out[key] = _value(f"{where}.{key}", v, rules[key], getattr(nominal, key))
    return out


def _lines(where: str, table: Any) -> dict[str, Pipe]:
    if not isinstance(table, dict):
        raise LegFileError(f"{where} = {table!r}: expected pipe tables, e.g. [lines.hose]")
    names = [f.name for f in dataclasses.fields(LEG.lines)]
    out: dict[str, Pipe] = {}
    for key, pipe in table.items():
        if key not in names:
            raise LegFileError(_known(f"{where}.{key}", key, names, "pipe"))
        nominal = getattr(LEG.lines, key)
        out[key] = dataclasses.replace(nominal, **_fields(f"{where}.{key}", pipe, nominal, _RULES["pipe"]))
    return out


def _check_together(source: str, leg: Leg) -> None:
    """Rules between fields: what no leg can have even when every value alone is allowed."""
    h, lim = leg.hdu, leg.limits
    if h.p_s <= h.p_0:
        raise LegFileError(f"{source}: hdu.p_s = {h.p_s:g} Pa must be above the return pressure hdu.p_0 = "
                           f"{h.p_0:g} Pa; fix either (both in Pa)")
    if h.p_max < h.p_s:
        raise LegFileError(f"{source}: hdu.p_s = {h.p_s:g} Pa is above hdu.p_max = {h.p_max:g} Pa, the ceiling of "
                           f"the chamber pressures; lower p_s or raise p_max")
    names = (("hip", "OA", "OB"), ("knee", "GC", "GD"), ("ankle", "HE", "HF"))
    for (joint, na, nb), (a, b) in zip(names, leg.geometry.levers, strict=True):
        if not abs(a - b) < lim.s_min or not lim.s_max < a + b:  # the HDU's triangle must close over its stroke
            raise LegFileError(f"{source}: the {joint} HDU's levers geometry.{na} = {a:g} m and geometry.{nb} = "
                               f"{b:g} m cannot make its pin lengths limits.L0 = {lim.L0:g} m to L0 + stroke = "
                               f"{lim.s_max:g} m (needs |{na} − {nb}| < L0 and L0 + stroke < {na} + {nb}); fix the "
                               "levers or the limits")
    for i, (lo, hi) in enumerate(zip(lim.theta_min, lim.theta_max, strict=True)):
        if lo >= hi:
            raise LegFileError(f"{source}: limits.theta_min[{i}] = {lo:g} rad is not below limits.theta_max[{i}] = "
                               f"{hi:g} rad; fix either (radians)")


def leg_from_mapping(data: Mapping[str, Any], source: str = "<leg>") -> Leg:
    """The nominal leg with the parameters of ``data`` (a parsed leg file) replaced, every value checked."""
    parts: dict[str, Any] = {}
    for name, table in data.items():
        where = f"{source}: [{name}]"
        if name not in TABLES:
            raise LegFileError(_known(where, name, list(TABLES), "table"))
        nominal = getattr(LEG, name)
        if name == "lines":
            values: dict[str, Any] = _lines(f"{source}: lines", table)
        else:
            values = _fields(f"{source}: {name}", table, nominal, _RULES[name])
        parts[name] = dataclasses.replace(nominal, **values)
    leg = dataclasses.replace(LEG, **parts)
    _check_together(source, leg)
    return leg


def load_leg(path: str | Path) -> Leg:
    """Read and check a leg file (TOML); every problem is one :class:`LegFileError` line."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise LegFileError(f"leg file {str(path)!r}: not found; give the path of a TOML leg file "
                           f"(docs/leg-file.md)") from None
    except IsADirectoryError:
        raise LegFileError(f"leg file {str(path)!r}: is a folder; give the path of a TOML leg file") from None
    except OSError as exc:
        raise LegFileError(f"leg file {str(path)!r}: cannot be read ({exc.strerror})") from None
    except UnicodeDecodeError as exc:
        raise LegFileError(f"leg file {str(path)!r}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise LegFileError(f"leg file {str(path)!r}: TOML syntax error: {exc}") from None
    return leg_from_mapping(data, source=str(path))


# --- writing -----------------------------------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    """A TOML float that reads back to exactly ``v``: repr (the shortest that round-trips: 1e-06, 2.5), or for
    large round numbers the shortest exponent form (9e+06, not 9000000.0)."""
    if isinstance(v, tuple):
        return "[" + ", ".join(_toml_value(c) for c in v) + "]"
    text = repr(float(v))
    if abs(v) >= 1e5 and "e" not in text:
        text = next(t for n in range(17) if float(t := f"{v:.{n}e}") == v)
    return text


def _changed(part: Any, nominal: Any) -> dict[str, Any]:
    return {f.name: getattr(part, f.name) for f in dataclasses.fields(part)
            if getattr(part, f.name) != getattr(nominal, f.name)}


def leg_to_toml(leg: Leg, comment: str | None = None) -> str:
    """A leg file for ``leg``: the fields that differ from nominal, under a header giving the digest."""
    lines = [f"# leg file (docs/leg-file.md): digest {leg.digest()}; every parameter left out is nominal"]
    lines += [f"# {c}".rstrip() for c in (comment.splitlines() if comment else [])]
    for name in TABLES:
        part, nominal = getattr(leg, name), getattr(LEG, name)
        if name == "lines":
            for pipe, values in ((p, _changed(getattr(part, p), getattr(nominal, p)))
                                 for p in (f.name for f in dataclasses.fields(part))):
                if values:
                    lines += ["", f"[lines.{pipe}]"] + [f"{k} = {_toml_value(v)}" for k, v in values.items()]
            continue
        values = _changed(part, nominal)
        if values:
            lines += ["", f"[{name}]"] + [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def write_leg(path: str | Path, leg: Leg, comment: str | None = None) -> None:
    """Write ``leg`` as a leg file, atomically: the file appears complete or not at all."""
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(leg_to_toml(leg, comment))
