"""The foot lines of the paper's Table 8 (two schemes of three lines; S1T2 and S2T2 are the same line).

Scheme 1 has different starts and one end, scheme 2 different starts and ends. The paper gives no timing; here each
line is a 2 s rest-to-rest quintic (docs/model.md §6 #31). S1T1 is the energy example of docs/model.md §5.6. Under the
geometric method S2T1 leaves the hip limit near its end (docs/model.md §5.4, §6 #30).
"""

from __future__ import annotations

from hil.trajectory.foot import FootTrajectory
from hil.trajectory.quintic import quintic_line

TABLE8_DURATION = 2.0  # s

# name -> (start, end), m; the five distinct lines, S2T2 omitted because it is S1T2
TABLE8_LINES: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "S1T1": ((0.0, -0.6), (0.4, -0.7)),
    "S1T2": ((0.0, -0.7), (0.4, -0.7)),
    "S1T3": ((0.0, -0.8), (0.4, -0.7)),
    "S2T1": ((0.0, -0.6), (0.4, -0.6)),
    "S2T3": ((0.0, -0.8), (0.4, -0.8)),
}
TABLE8_ALIASES = {"S2T2": "S1T2"}


def table8_line(name: str, duration: float = TABLE8_DURATION, dt: float = 1e-3) -> FootTrajectory:
    """One Table-8 line by name ("S1T1" … "S2T3"; "S2T2" is accepted as the same line as "S1T2")."""
    key = TABLE8_ALIASES.get(name.upper(), name.upper())
    if key not in TABLE8_LINES:
        known = ", ".join([*TABLE8_LINES, *TABLE8_ALIASES])
        raise KeyError(f"unknown Table-8 line {name!r}; known: {known}")
    start, end = TABLE8_LINES[key]
    return quintic_line(start, end, duration, dt, name=key, source="table8")


def table8_lines(duration: float = TABLE8_DURATION, dt: float = 1e-3) -> list[FootTrajectory]:
    """The five distinct Table-8 lines, in the order S1T1, S1T2, S1T3, S2T1, S2T3."""
    return [table8_line(name, duration, dt) for name in TABLE8_LINES]
