"""The figures' method styles (hil.offline.method_styles) and the report's phases: pure, no figure is drawn except
one bar chart on an Agg canvas."""

from __future__ import annotations

import pytest

from hil.offline.evaluate import METHODS
from hil.offline.method_styles import (
    EMPHASIS_WIDTH,
    FADED_ALPHA,
    OUT_OF_LIMITS,
    STYLES,
    bar_entries,
    draw_energy_bars,
    line_kwargs,
    ordered,
)
from hil.service.log_records import foot_phases
from hil.service.path_energy import PATH_METHODS, PLANNER_METHOD

pytestmark = pytest.mark.compute  # nothing here is timed by the wall clock (tests/conftest.py)


def test_every_method_has_its_own_colour_and_one_legend_order() -> None:
    methods = set(METHODS) | set(PATH_METHODS) | {PLANNER_METHOD}
    assert methods <= set(STYLES), methods - set(STYLES)
    looks = [(s.color, s.linestyle) for s in STYLES.values()]
    assert len({s.color for s in STYLES.values()}) == len(STYLES) and len(set(looks)) == len(looks)
    assert ordered(reversed(METHODS)) == ordered(METHODS) == [m for m in STYLES if m in METHODS]
    assert ordered(["zz_new", "geometric", "eiknn_exact"]) == ["eiknn_exact", "geometric", "zz_new"]


def test_eiknn_and_the_dp_on_top_and_out_of_limits_faded_and_said() -> None:
    others = [m for m in STYLES if m not in ("eiknn_exact", "dp")]
    for m in ("eiknn_exact", "dp"):
        top = line_kwargs(m)
        assert top["linewidth"] == EMPHASIS_WIDTH and all(top["zorder"] > line_kwargs(o)["zorder"] for o in others)
        assert all(top["linewidth"] > line_kwargs(o)["linewidth"] for o in others)
    faded = line_kwargs("dls", within_limits=False)
    assert faded["alpha"] == FADED_ALPHA and faded["label"] == f"dls ({OUT_OF_LIMITS})"
    assert line_kwargs("dls")["alpha"] == 1.0 and line_kwargs("dls")["label"] == "dls"


def test_the_bar_chart_omits_out_of_limit_methods_and_sorts() -> None:
    energies = {"geometric": 9.98, "dls": 7.1, "eiknn_exact": 7.95, "dp": 7.90, "eiknn": None, "least_power": 8.48}
    within = {"geometric": True, "dls": False, "eiknn_exact": True, "dp": True, "eiknn": True, "least_power": True}
    entries = bar_entries(energies, within)
    assert entries == [("dp", 7.90), ("eiknn_exact", 7.95), ("least_power", 8.48), ("geometric", 9.98)]
    assert bar_entries({"dp": 5.0, "dp_planner": 5.0}, {"dp": True, "dp_planner": True})[0][0] == "dp"  # ties: order

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    draw_energy_bars(ax, entries, "S1T1", left_out=["dls", "eiknn"])
    assert [t.get_text() for t in ax.get_yticklabels()] == [m for m, _ in entries]
    assert len(ax.patches) == len(entries)
    assert any(OUT_OF_LIMITS in t.get_text() and "dls" in t.get_text() for t in ax.texts)
    plt.close(fig)


def test_report_phases_keep_the_hold_out_of_both() -> None:
    foot = [(i, {"phase": p, "tracking": p == "track"}) for i, p in
            enumerate(["hold", "hold", "approach", "settle", "track", "track", "hold"])]  # fmt: skip
    approach, tracking = foot_phases(foot)
    assert approach.tolist() == [False, False, True, True, False, False, False]
    assert tracking.tolist() == [False, False, False, False, True, True, False]
    old = [(0, {"tracking": False}), (1, {"tracking": True}), (2, {})]  # logs before the phase field, and before both
    assert foot_phases(old)[1].tolist() == [False, True, True] and not foot_phases(old)[0].any()
