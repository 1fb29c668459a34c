"""How each IK method looks in every figure (`hil evaluate --out`, `hil report`): the one table of colour, line style
and legend order, the emphasis of the two results that matter, the fading of methods outside the limits, and the
bar chart of energy per method.

Why a table: with a grey fallback for methods it did not name, three methods were drawn in the same grey over EIKNN
and the DP, and the lowest visible curve was a method outside the limits (issue 24). Every method of
:data:`hil.offline.evaluate.METHODS` has its own colour here (a test holds the table to that list); EIKNN in exact
closure and the DP are drawn last, thicker; a method that leaves a stroke, speed or acceleration limit is drawn
faded and labelled "out of limits", and left out of the bar chart (its energy is no fair comparison).
Pure apart from the drawing functions, which take a matplotlib ``Axes``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class MethodStyle:
    color: str
    linestyle: str
    emphasis: bool = False  # drawn on top and thicker: the service's method and the optimum it approximates


# Legend order, everywhere: the two results first, then the other networks, then the baselines from the best
# (in model-P energy on the default set) to the worst. Colours: matplotlib's tab10 and a few named ones, no two alike.
STYLES: dict[str, MethodStyle] = {
    "eiknn_exact": MethodStyle("tab:red", "-", emphasis=True),
    "dp": MethodStyle("black", "--", emphasis=True),
    "dp_planner": MethodStyle("tab:gray", ":"),
    "eiknn": MethodStyle("tab:orange", "-"),
    "paper_eiknn_exact": MethodStyle("tab:brown", "-"),
    "paper_eiknn": MethodStyle("tab:pink", "--"),
    "least_power": MethodStyle("tab:purple", "-."),
    "dls": MethodStyle("tab:green", "-"),
    "dls_clik": MethodStyle("tab:olive", "--"),
    "gradient_projection": MethodStyle("tab:cyan", "-."),
    "geometric": MethodStyle("tab:blue", "-"),
}
UNKNOWN = MethodStyle("darkgoldenrod", ":")  # a method added to evaluate without a style here (a test fails then)
OUT_OF_LIMITS = "out of limits"
LINE_WIDTH, EMPHASIS_WIDTH = 1.1, 2.6
FADED_ALPHA = 0.3


_RANK = {m: i for i, m in enumerate(STYLES)}


def ordered(methods: Iterable[str]) -> list[str]:
    """``methods`` in the legend order of :data:`STYLES` (unknown ones last, by name)."""
    return sorted(methods, key=lambda m: (_RANK.get(m, len(_RANK)), m))


def style(method: str) -> MethodStyle:
    return STYLES.get(method, UNKNOWN)


def label(method: str, within_limits: bool = True) -> str:
    return method if within_limits else f"{method} ({OUT_OF_LIMITS})"


def line_kwargs(method: str, within_limits: bool = True) -> dict[str, Any]:
    """matplotlib ``plot`` keywords of ``method``'s line: colour, style, width, z-order, alpha and legend label."""
    s = style(method)
    return {"color": s.color, "linestyle": s.linestyle, "linewidth": EMPHASIS_WIDTH if s.emphasis else LINE_WIDTH,
            "zorder": 10 if s.emphasis else 3, "alpha": 1.0 if within_limits else FADED_ALPHA,
            "label": label(method, within_limits)}  # fmt: skip


def bar_entries(energies: Mapping[str, float | None], within_limits: Mapping[str, bool]) -> list[tuple[str, float]]:
    """(method, energy) of the methods within the limits and with an energy, lowest energy first."""
    kept = [(m, float(e)) for m, e in energies.items() if e is not None and within_limits.get(m, False)]
    return sorted(kept, key=lambda item: (item[1], _RANK.get(item[0], len(_RANK))))


def draw_energy_bars(ax: Any, entries: list[tuple[str, float]], title: str, left_out: Iterable[str] = ()) -> None:
    """Horizontal bars of ``entries`` (from :func:`bar_entries`), lowest at the top, each labelled with its energy;
    ``left_out``: the methods not drawn (outside the limits, or no solution), named under the axis."""
    names = [m for m, _ in entries]
    values = [e for _, e in entries]
    y = list(range(len(entries)))
    colors = [style(m).color for m in names]
    bars = ax.barh(y, values, color=colors, edgecolor="black",
                   linewidth=[1.6 if style(m).emphasis else 0.4 for m in names])  # fmt: skip
    for bar, value in zip(bars, values, strict=True):
        ax.text(bar.get_width(), bar.get_y() + bar.get_height() / 2, f" {value:.2f}", va="center", fontsize=7)
    ax.set_yticks(y, names, fontsize=7)
    for tick, m in zip(ax.get_yticklabels(), names, strict=True):
        if style(m).emphasis:
            tick.set_fontweight("bold")
    ax.invert_yaxis()
    ax.set_xlim(0.0, 1.18 * max(values, default=1.0))
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("model-P loss energy (J)", fontsize=8)
    left_out = list(left_out)
    if left_out:
        ax.annotate(f"not shown, {OUT_OF_LIMITS}: {', '.join(ordered(left_out))}", xy=(0.0, -0.2),
                    xycoords="axes fraction", fontsize=6, va="top", wrap=True)  # fmt: skip
