"""The Foxglove layout of `hil view`, built from the view's own topic names: ops/foxglove/eiknn-leg.json.

The 3D view (the leg, its cylinders, the foot and its path) beside the foot error, the valve commands, the chamber
pressures and the model-P energy of each IK method on the running path, with the lifecycle and phase as states.
`python -m hil.view.layout` writes the file; a test keeps it equal to what this module builds.
"""

from __future__ import annotations

import json
from pathlib import Path

import foxglove.layouts as fl

from hil.service.schemas import CHANNELS, HDUS
from hil.view.picture import FOOT_ERROR, HIP_HEIGHT, SCENE

LAYOUT_FILE = Path(__file__).resolve().parents[2] / "ops" / "foxglove" / "eiknn-leg.json"
_HDU_COLOURS = ("#4e79a7", "#f28e2b", "#59a14f")
METHODS = tuple(CHANNELS["/energy"]["properties"]["path_model_P"]["properties"])
_METHOD_COLOURS = {"eiknn_exact": "#d62728", "dp": "#1f77b4", "dp_planner": "#17becf", "geometric": "#7f7f7f",
                   "dls": "#bcbd22"}  # fmt: skip


def _plot(title: str, series: list[fl.PlotSeries]) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=series))


def _per_hdu(title: str, path: str, style: str = "solid") -> list[fl.PlotSeries]:
    return [fl.PlotSeries(value=f"{path}[{i}]", label=f"{title} {hdu}", color=_HDU_COLOURS[i], line_style=style)
            for i, hdu in enumerate(HDUS)]  # type: ignore[arg-type]  # fmt: skip


def layout() -> fl.Layout:
    three_d = fl.ThreeDeePanel(title="leg", config=fl.ThreeDeeConfig(
        # world: the leg upright in the x-z plane, seen from the side (drag to orbit)
        follow_tf="world", topics={SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        camera_state=fl.ThreeDeeCameraState(distance=2.2, perspective=False, phi=90.0, theta_offset=0.0,
                                            target_offset=(0.1, 0.0, HIP_HEIGHT - 0.45))))  # fmt: skip
    foot_error = _plot("foot error [m]", [fl.PlotSeries(value=f"{FOOT_ERROR}.error", label="|desired − actual|")])
    commands = _plot("valve commands [V]", _per_hdu("u", "/command.u"))
    pressures = _plot("chamber pressures [Pa]", _per_hdu("p1", "/state.p1") + _per_hdu("p2", "/state.p2", "dashed"))
    energy = _plot("model-P energy on the running path [J]", [
        fl.PlotSeries(value=f"/energy.path_model_P.{m}", label=m, color=_METHOD_COLOURS.get(m)) for m in METHODS])
    states = fl.StateTransitionsPanel(config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value="/health.state", label="lifecycle"),
        fl.StateTransitionsSeries(value="/foot.phase", label="phase")]))  # fmt: skip

    def column(*panels: fl.BasePanel) -> fl.SplitContainer:
        return fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in panels])

    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=column(three_d, states)),
        fl.SplitItem(proportion=1.5, content=column(foot_error, energy)),
        fl.SplitItem(proportion=1.5, content=column(commands, pressures)),
    ]))  # fmt: skip


def layout_json() -> str:
    """The layout as the file holds it: indented, so that a change reads as a diff."""
    return json.dumps(json.loads(layout().to_json()), indent=2, ensure_ascii=False) + "\n"


if __name__ == "__main__":
    LAYOUT_FILE.parent.mkdir(parents=True, exist_ok=True)
    LAYOUT_FILE.write_text(layout_json())
    print(f"wrote {LAYOUT_FILE}")
