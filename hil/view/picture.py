"""The service's records as a picture of the leg: Foxglove messages from `/state`, `/setpoint`, `/foot`, `/path` (pure).

`LegPicture.update(channel, record, payload, stamp_ns)` takes one telemetry record (a Zenoh sample live, a log
message in replay: the same call) and returns what the view publishes for it, as `(topic, message)` pairs:

- the record itself on its own topic (`/state`, `/command`, `/energy`, ...), the payload as it came;
- `/state` → `/tf`: the measured tree `hip → measured/thigh → measured/shank → measured/foot` from the joint angles
  of the filtered HDU displacements (`hil.leg.drive.joint_angle`, the map the service's /foot uses), and `/scene`:
  the leg, its three HDUs as cylinders between their pins with the extension written beside each, the commanded
  leg, the desired and actual foot and their trails, and the foot's path ahead (`path/ahead`: a line strip of the
  latest `/path` record's points due in the next AHEAD_S seconds after the /state record's time, :func:`path_ahead`;
  for a stream, the line from the desired foot to the latest target);
- `/setpoint` → `/tf`: the commanded tree `hip → commanded/...` from the IK's joint angles;
- `/foot` → `/foot_error`: the distance between desired and actual foot, for the plot panel;
- `/path` (sent by the service when its path changes, hil.cycle.path_record) is kept for the scene.

Each frame sits at its link's proximal joint, x along the link, rotated by the joint angle about z (the leg's plane
is the hip frame's x-y plane, docs/model.md §1.1); `foot` is the foot tip I, so its position in `hip` is
`hil.leg.kinematics.foot_position(theta)`. `world → hip` turns the leg upright (hip y up becomes world z) at
HIP_HEIGHT above Foxglove's ground grid. Every message of one record carries `stamp_ns` as its timestamp.
"""

from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np
from foxglove.messages import (
    Color,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    TextPrimitive,
    Timestamp,
    Vector3,
)

from hil.leg.drive import joint_angle
from hil.leg.params import LEG, Leg
from hil.leg.pins import leg_points
from hil.service.schemas import HDUS

TF = "/tf"
SCENE = "/scene"
FOOT_ERROR = "/foot_error"
TREES = ("measured", "commanded")
LINKS = ("thigh", "shank", "foot")
HIP_HEIGHT = 1.0  # m of the hip above the ground grid: the foot reaches about 0.9 m below the hip
EYE = 0.03  # m of piston rod drawn beyond the barrel at full retraction (a drawing choice, not a model parameter)
TRAIL = 600  # points of the desired and actual foot paths kept: 30 s at the telemetry's 20 Hz
TRAIL_STEP = 5e-4  # m the foot moves before a new trail point: a held foot does not fill the trail
AHEAD_S = 2.0  # s of the path ahead drawn: 40 % of the demo's line there and back, a stride of the gait
DUE_SLACK = 1e-9  # s: a point due now is ahead (service times are sums of periods: their rounding is far below)

FOOT_ERROR_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "eiknn.FootError", "type": "object",
    "description": "hil view: |desired − actual| of the /foot record of the same cycle",
    "properties": {"cycle": {"type": "integer"}, "t": {"type": "number"},
                   "error": {"type": "number", "description": "foot tracking error [m]"},
                   "phase": {"type": "string", "description": "/foot's phase (hold, approach, settle, track)"}},
    "required": ["cycle", "t", "error"]}  # fmt: skip

_MEASURED = Color(r=0.30, g=0.50, b=0.80, a=1.0)
_COMMANDED = Color(r=1.0, g=0.55, b=0.10, a=0.6)
_BARREL = Color(r=0.45, g=0.47, b=0.50, a=1.0)
_ROD = Color(r=0.85, g=0.87, b=0.90, a=1.0)
_DESIRED = Color(r=0.15, g=0.75, b=0.30, a=1.0)
_ACTUAL = Color(r=0.20, g=0.40, b=0.95, a=1.0)
_TEXT = Color(r=1.0, g=1.0, b=1.0, a=1.0)
_AHEAD = Color(r=1.0, g=0.85, b=0.15, a=0.9)
_UPRIGHT = Quaternion(x=math.sqrt(0.5), y=0.0, z=0.0, w=math.sqrt(0.5))  # +90° about x: hip y → world z


def timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000)


def _about_z(angle: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(angle / 2), w=math.cos(angle / 2))


def _finite(values: Any) -> np.ndarray | None:
    """The record's array as floats, or None when it is absent or holds a null (NaN in JSON)."""
    if not isinstance(values, list) or any(v is None for v in values):
        return None
    array = np.asarray(values, dtype=float)
    return array if np.isfinite(array).all() else None


def joint_transforms(tree: str, theta: np.ndarray, stamp_ns: int, leg: Leg = LEG) -> FrameTransforms:
    """`world → hip → <tree>/thigh → <tree>/shank → <tree>/foot` of the pose ``theta``."""
    l1, l2, l3 = leg.geometry.links
    t1, t2, t3 = (float(v) for v in theta)
    stamp = timestamp(stamp_ns)

    def frame(parent: str, child: str, x: float, y: float, angle: float) -> FrameTransform:
        return FrameTransform(timestamp=stamp, parent_frame_id=parent, child_frame_id=child,
                              translation=Vector3(x=x, y=y, z=0.0), rotation=_about_z(angle))

    thigh, shank, foot = (f"{tree}/{link}" for link in LINKS)
    return FrameTransforms(transforms=[
        FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id="hip",
                       translation=Vector3(x=0.0, y=0.0, z=HIP_HEIGHT), rotation=_UPRIGHT),
        frame("hip", thigh, 0.0, 0.0, t1),
        frame(thigh, shank, l1, 0.0, t2),
        frame(shank, foot, l2 + l3 * math.cos(t3), l3 * math.sin(t3), t3),
    ])  # fmt: skip


def path_ahead(path: dict[str, Any], t: float | None, horizon: float = AHEAD_S) -> np.ndarray:
    """(m, 2) points of a /path record due within ``horizon`` s from service time ``t``, in the order the foot meets
    them: from ``t − t_start`` along the path (wrapping around a looping path; none past an unlooped one's end), or
    from its start while it is not being followed (``t_start`` null: holding, approaching its start)."""
    points = np.asarray(path.get("points") or [], dtype=float).reshape(-1, 2)
    if not len(points):
        return points
    t_start, duration = path.get("t_start"), float(path["duration"])
    tau = 0.0 if t_start is None or t is None else t - float(t_start)
    due = np.arange(len(points)) * float(path["dt"]) - tau  # s until the foot is at each point
    if path.get("loop") and duration > 0:
        due = (due + DUE_SLACK) % duration - DUE_SLACK
    keep = np.flatnonzero((due >= -DUE_SLACK) & (due <= horizon + DUE_SLACK))
    return points[keep[np.argsort(due[keep], kind="stable")]]


def _point(xy: np.ndarray) -> Point3:
    return Point3(x=float(xy[0]), y=float(xy[1]), z=0.0)


def _pose(xy: np.ndarray, orientation: Quaternion | None = None) -> Pose:
    return Pose(position=Vector3(x=float(xy[0]), y=float(xy[1]), z=0.0),
                orientation=orientation or Quaternion(w=1.0))


def _cylinder(start: np.ndarray, end: np.ndarray, diameter: float, color: Color) -> CylinderPrimitive:
    """A cylinder from ``start`` to ``end`` in the hip plane (Foxglove's cylinder runs along its own z)."""
    axis = end - start
    length = float(np.hypot(*axis))
    ux, uy = axis / length
    # z onto (ux, uy, 0): a quarter turn about z × u = (−uy, ux, 0)
    half = math.sqrt(0.5)
    orientation = Quaternion(x=-uy * half, y=ux * half, z=0.0, w=half)
    return CylinderPrimitive(pose=_pose((start + end) / 2, orientation),
                             size=Vector3(x=diameter, y=diameter, z=length), bottom_scale=1.0, top_scale=1.0,
                             color=color)  # fmt: skip


def hdu_cylinders(pins: np.ndarray, displacement: np.ndarray, leg: Leg = LEG) -> list[CylinderPrimitive]:
    """Barrel from each base pin, rod from the barrel's end to the rod pin: the rod's length shows the extension."""
    bore = math.sqrt(4.0 * leg.hdu.A1 / math.pi)
    rod = math.sqrt(4.0 * (leg.hdu.A1 - leg.hdu.A2) / math.pi)
    out = []
    for (base, tip), dx in zip(pins, displacement, strict=True):
        u = (tip - base) / np.hypot(*(tip - base))
        barrel_end = base + (leg.limits.L0 - EYE) * u
        out.append(_cylinder(base, barrel_end, bore + 0.01, _BARREL))
        if dx + EYE > 1e-4:
            out.append(_cylinder(barrel_end, tip, rod, _ROD))
    return out


class LegPicture:
    """The latest of each record and the foot's paths; turns each record into the view's messages."""

    def __init__(self, leg: Leg = LEG) -> None:
        self.leg = leg
        self.measured: np.ndarray | None = None  # joint angles from the filtered displacements
        self.displacement: np.ndarray | None = None
        self.commanded: np.ndarray | None = None
        self.foot: dict[str, Any] | None = None
        self.desired_path: collections.deque[np.ndarray] = collections.deque(maxlen=TRAIL)
        self.actual_path: collections.deque[np.ndarray] = collections.deque(maxlen=TRAIL)
        self.path: dict[str, Any] | None = None  # the latest /path record
        self.t: float | None = None  # service time of the latest /state record: where the path ahead begins

    def update(self, channel: str, record: dict[str, Any], payload: bytes, stamp_ns: int) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = [(channel, payload)]
        if channel == "/state":
            s = _finite(record.get("s_filt"))
            if s is not None:
                theta = joint_angle(s + self.leg.limits.L0, self.leg)
                if np.isfinite(theta).all():
                    self.measured, self.displacement = theta, s
                    if isinstance(t := record.get("t"), int | float):
                        self.t = float(t)
                    out += [(TF, joint_transforms("measured", theta, stamp_ns, self.leg)),
                            (SCENE, self.scene(stamp_ns))]
        elif channel == "/setpoint":
            theta = _finite(record.get("theta"))
            if theta is not None:
                self.commanded = theta
                out.append((TF, joint_transforms("commanded", theta, stamp_ns, self.leg)))
        elif channel == "/path":
            if record.get("mode") in ("path", "stream") and isinstance(record.get("points"), list):
                self.path = record
        elif channel == "/foot":
            desired, actual = _finite(record.get("desired")), _finite(record.get("actual"))
            if desired is not None and actual is not None:
                self.foot = record
                _extend(self.desired_path, desired)
                _extend(self.actual_path, actual)
                out.append((FOOT_ERROR, {"cycle": record.get("cycle"), "t": record.get("t"),
                                         "error": float(np.hypot(*(desired - actual))),
                                         "phase": record.get("phase", "")}))  # fmt: skip
        return out

    def scene(self, stamp_ns: int) -> SceneUpdate:
        stamp = timestamp(stamp_ns)
        entities = []
        if self.measured is not None and self.displacement is not None:
            points = leg_points(self.measured, self.leg)
            texts = [TextPrimitive(pose=_pose(pins.mean(axis=0) + np.array([0.0, 0.03])), billboard=True,
                                   font_size=14.0, scale_invariant=True, color=_TEXT,
                                   text=f"{name} {1e3 * dx:.1f} mm ({100 * dx / self.leg.limits.stroke:.0f} %)")
                     for name, pins, dx in zip(HDUS, points.pins, self.displacement, strict=True)]  # fmt: skip
            entities.append(SceneEntity(
                timestamp=stamp, frame_id="hip", id="measured/leg",
                lines=[LinePrimitive(points=[_point(p) for p in points.joints], thickness=0.02, color=_MEASURED)],
                spheres=[SpherePrimitive(pose=_pose(p), size=Vector3(x=0.035, y=0.035, z=0.035), color=_MEASURED)
                         for p in points.joints[:3]],
                cylinders=hdu_cylinders(points.pins, self.displacement, self.leg), texts=texts))  # fmt: skip
        if self.commanded is not None:
            joints = leg_points(self.commanded, self.leg).joints
            entities.append(SceneEntity(timestamp=stamp, frame_id="hip", id="commanded/leg", lines=[
                LinePrimitive(points=[_point(p) for p in joints], thickness=0.008, color=_COMMANDED)]))
        if self.foot is not None:
            entities.append(SceneEntity(timestamp=stamp, frame_id="hip", id="foot", spheres=[
                SpherePrimitive(pose=_pose(np.asarray(self.foot[key], dtype=float)),
                                size=Vector3(x=size, y=size, z=size), color=color)
                for key, size, color in (("desired", 0.03, _DESIRED), ("actual", 0.022, _ACTUAL))],
                lines=[LinePrimitive(points=[_point(p) for p in path], thickness=0.004, color=color)
                       for path, color in ((self.desired_path, _DESIRED), (self.actual_path, _ACTUAL))
                       if len(path) > 1]))  # fmt: skip
        if self.path is not None:  # sent even with nothing ahead (holding at the end): it replaces the last line
            ahead = self.ahead()
            entities.append(SceneEntity(timestamp=stamp, frame_id="hip", id="path/ahead", lines=[
                LinePrimitive(type=LinePrimitiveLineType.LineStrip, points=[_point(p) for p in ahead],
                              thickness=0.006, color=_AHEAD)] if len(ahead) > 1 else []))  # fmt: skip
        return SceneUpdate(entities=entities)

    def ahead(self) -> np.ndarray:
        """The foot's path ahead as the scene draws it: the /path record's points due next; for a stream, from the
        desired foot to the latest target."""
        path = self.path
        if path is None:
            return np.empty((0, 2))
        if path["mode"] == "stream":
            target = _finite(path.get("target"))
            desired = _finite(self.foot.get("desired")) if self.foot is not None else None
            return np.array([desired, target]) if target is not None and desired is not None else np.empty((0, 2))
        return path_ahead(path, self.t)


def _extend(path: collections.deque[np.ndarray], point: np.ndarray) -> None:
    if not path or np.hypot(*(point - path[-1])) >= TRAIL_STEP:
        path.append(point)
