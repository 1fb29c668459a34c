"""The JSON schema of every MCAP channel and Zenoh key: the one definition of what the service publishes.

A channel `/state` is logged to MCAP under that topic and published on Zenoh as `<prefix>/state`.
Arrays of three are per HDU in the order hip, knee, ankle; all values are SI (m, m/s, Pa, V, W, J, s) except the
timing figures, which are in microseconds as their names say. `EXAMPLES` holds one valid record per channel; the
tests, the benchmarks and docs/telemetry.md use it.
"""

from __future__ import annotations

import json
import math
from typing import Any

SCHEMA_ENCODING = "jsonschema"  # Foxglove reads JSON messages whose schema is a JSON Schema
MESSAGE_ENCODING = "json"

HDUS = ("hip", "knee", "ankle")


def _per_hdu(description: str, unit: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
            "description": f"{description} [{unit}], per HDU (hip, knee, ankle)"}


def _xy(description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2,
            "description": f"{description} [m], foot (x, y) in the hip frame"}


def _counter(description: str) -> dict[str, Any]:
    return {"type": "integer", "minimum": 0, "description": description}


_CYCLE = _counter("control cycle number since the service started")
_T = {"type": "number", "description": "service time of the cycle [s], monotonic, since the service started"}


def _object(title: str, description: str, properties: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "description": description,
            "type": "object", "properties": {"cycle": _CYCLE, "t": _T, **properties}, "required": required}


CHANNELS: dict[str, dict[str, Any]] = {
    "/state": _object("eiknn.State", "measured and Kalman-filtered HDU state, every cycle", {
        "s_meas": _per_hdu("measured HDU displacement s", "m"),
        "s_filt": _per_hdu("filtered HDU displacement s", "m"),
        "v_filt": _per_hdu("filtered HDU velocity ds/dt", "m/s"),
        "p1": _per_hdu("measured pressure of chamber 1 (cap side, area A1)", "Pa"),
        "p2": _per_hdu("measured pressure of chamber 2 (rod side, area A2)", "Pa"),
    }, ["s_meas", "s_filt", "v_filt", "p1", "p2"]),
    "/setpoint": _object("eiknn.Setpoint", "what the IK asked for this cycle", {
        "theta": _per_hdu("joint angles from the IK (theta1, theta2, theta3)", "rad"),
        "s_ref": _per_hdu("HDU displacement setpoint", "m"),
        "v_ref": _per_hdu("HDU velocity setpoint (feed-forward)", "m/s"),
        "foot_desired": _xy("desired foot position"),
    }, ["theta", "s_ref", "v_ref", "foot_desired"]),
    "/command": _object("eiknn.Command", "valve commands sent on CAN this cycle", {
        "u": _per_hdu("servo-valve command voltage", "V"),
        "enabled": {"type": "boolean", "description": "false: the valves are held at their null command"},
        "flow_gain_extend": _per_hdu("the servo's adapted flow gain while extending: the rig's valve flow over the "
                                     "nominal valve law's (1: as modelled; reset to 1 while not commanding)", "1"),
        "flow_gain_retract": _per_hdu("likewise while retracting", "1"),
        "velocity_offset": _per_hdu("the servo's adapted velocity offset: piston speed the valve flow does not "
                                    "explain (a disturbance flow; 0 while not commanding)", "m/s"),
        "leakage_factor": _per_hdu("the servo's adapted internal leakage over the nominal C_ip: the inversion adds "
                                   "this times C_ip·(p1 − p2) (1: as modelled; reset to 1 while not commanding)", "1"),
    }, ["u", "enabled"]),
    "/foot": _object("eiknn.Foot", "foot tracking: desired and actual (forward kinematics of the filtered state)", {
        "desired": _xy("desired foot position"),
        "actual": _xy("actual foot position"),
        "tracking": {"type": "boolean", "description": "following the path (not holding or moving to its start)"},
        "phase": {"type": "string", "enum": ["hold", "approach", "settle", "track"],
                  "description": "hold: the setpoint computed without commanding (desired is the path's start); "
                                 "approach/settle: the move to the path's start; track: following it"},
    }, ["desired", "actual"]),
    "/energy": _object("eiknn.Energy", "energy accounting per HDU (docs/model.md §2.6: model P, measured power, "
                                       "drawn from the supply)", {
        "p_valve": _per_hdu("model-P loss power in the valve metering edges", "W"),
        "p_pipe": _per_hdu("model-P loss power in hoses and passages (local + along-path)", "W"),
        "p_fric": _per_hdu("model-P friction loss power", "W"),
        "p_hyd_meas": _per_hdu("hydraulic power from the measured chamber pressures", "W"),
        "p_drawn": _per_hdu("power drawn from the supply, p_s·q_s: the valve law's supply-edge flow at the held "
                            "command and the measured pressures (return p_0 not credited; docs/model.md §2.6)", "W"),
        "e_valve": _per_hdu("cumulative valve loss energy since start", "J"),
        "e_pipe": _per_hdu("cumulative pipe loss energy since start", "J"),
        "e_fric": _per_hdu("cumulative friction loss energy since start", "J"),
        "e_hyd_meas": _per_hdu("cumulative hydraulic energy from measured pressures since start", "J"),
        "e_drawn": _per_hdu("cumulative energy drawn from the supply since start", "J"),
        "path_model_P": {"type": "object", "properties": {
            m: {"type": ["number", "null"], "description": f"{m} [J]; null where it leaves the limits"}
            for m in ("eiknn_exact", "geometric", "dls", "dp", "dp_planner")},
            "description": "while tracking a known path: the model-P energy [J] that exact-closure EIKNN, the "
                           "geometric constraint, DLS and the lattice DP spend on the same foot path from the start "
                           "of the motion to this cycle's sample (computed at load with hil evaluate's functions; "
                           "null where a method leaves the limits), and dp_planner's with control.planner = \"dp\"; "
                           "absent otherwise"},
        "path_t": {"type": "number", "description": "time along the path of this cycle's sample [s], since the "
                                                    "motion started (with path_model_P)"},
    }, ["p_valve", "p_pipe", "p_fric", "p_hyd_meas", "p_drawn", "e_valve", "e_pipe", "e_fric", "e_hyd_meas",
        "e_drawn"]),
    "/timing": _object("eiknn.Timing", "cycle timing", {
        "period_us": {"type": "number", "description": "time since the previous cycle started [us]"},
        "jitter_us": {"type": "number", "description": "start of this cycle minus its deadline [us]"},
        "compute_us": {"type": "number", "description": "read + update + write of this cycle [us]"},
        "stages_us": {"type": "object", "additionalProperties": {"type": "number"},
                      "description": "compute time per stage [us], e.g. read, estimate, ik, servo, write"},
        "overruns": _counter("cycles whose compute ran past the deadline, since start"),
    }, ["period_us", "jitter_us", "compute_us", "overruns"]),
    "/health": _object("eiknn.Health", "lifecycle state, fault and rejection counters", {
        "state": {"type": "string", "description": "lifecycle state, e.g. unconfigured, inactive, active, fault"},
        "fault": {"type": ["string", "null"], "description": "why the service is in fault; null when none"},
        "rejected": {"type": "object", "additionalProperties": {"type": "integer", "minimum": 0},
                     "description": "frames rejected since start, per reason (stale, repeated, checksum, ...)"},
        "log_dropped": _counter("MCAP records dropped because the log queue was full or the log degraded"),
        "telemetry_dropped": _counter("telemetry records dropped because the publisher queue was full"),
        "fault_detail": {"type": "string", "description": "more about the fault (e.g. the CAN error); empty if none"},
        "degraded": {"type": "boolean", "description": "true while something short of a fault is degraded"},
        "degraded_causes": {"type": "array", "items": {"type": "string", "enum": ["logging", "pressures"]},
                            "description": "what is degraded: logging (MCAP writes failed), pressures (the "
                                           "firmware reports a failed pressure sensor: the servo uses nominal "
                                           "pressures, the measured-power term is unknown)"},
        "spikes_rejected": {"type": "array", "items": {"type": "integer", "minimum": 0}, "minItems": 3,
                            "maxItems": 3, "description": "displacement readings the Kalman gate rejected since "
                                                          "start, per HDU (hip, knee, ankle)"},
        "clamped_cycles": _counter("cycles whose EIKNN output was clamped to the joint limits, since start"),
        "frame_timing": {"type": "string", "enum": ["counter", "arrival"],
                         "description": "what times the displacement frames for the filter: counter (the "
                                        "sampling time from the frame counter and the rig's learnt schedule) or "
                                        "arrival (while learning it, or when the rig keeps no fixed schedule)"},
        "preview": {"type": "string", "enum": ["path", "posture_only", "not_used"],
                    "description": "what the IK network saw of the path ahead in the last solve: path (the policy "
                                   "network with its preview of the trajectory), posture_only (the policy network "
                                   "with none: streamed targets, the preview extrapolated from the foot velocity), "
                                   "not_used (the paper's network or the DP planner)"},
        "following_error": {"type": "number", "description": "largest |s_ref − s_filt| over the HDUs this cycle "
                                                             "[m] while commanding (0 otherwise); a fault above "
                                                             "control.following_error"},
    }, ["state", "fault", "rejected"]),
    "/path": _object("eiknn.Path", "the foot path the cycle follows, sent when it changes (a load, a streamed target, "
                                   "the configuration's trajectory at start, the motion's start after the approach, a "
                                   "disarm), never per cycle; on Zenoh a `get` on `<prefix>/path` answers the latest", {
        "mode": {"type": "string", "enum": ["path", "stream"],
                 "description": "path: a known path (its samples in points); stream: streamed targets (no path "
                                "ahead is known: the latest target in target)"},
        "name": {"type": "string", "description": "the trajectory's name (a file's name, table8, gait, stream, ...)"},
        "source": {"type": "string", "description": "where it came from: table8, gait, excite, random, file, stream"},
        "loop": {"type": "boolean", "description": "points wrap around after duration (a cyclic path, or an open "
                                                  "one played there and back); false: the leg holds the last point"},
        "dt": {"type": "number", "description": "time between two points along the path [s] (a whole number of "
                                                "control periods)"},
        "duration": {"type": "number", "description": "time along the path that points span [s]: the loop's period, "
                                                      "or the time of the last point"},
        "points": {"type": "array", "items": {"type": "array", "items": {"type": "number"}, "minItems": 2,
                                              "maxItems": 2},
                   "description": "desired foot (x, y) in the hip frame [m] at times 0, dt, 2·dt, ... along the path "
                                  "(the cycle's own samples, every dt/period-th); empty for a stream"},
        "t_start": {"type": ["number", "null"], "description": "service time [s] (as t) at which the path's time 0 "
                                                               "was taken: the motion's start after the approach; "
                                                               "null while not following it (holding, approaching)"},
        "target": {"type": ["array", "null"], "items": {"type": "number"}, "minItems": 2, "maxItems": 2,
                   "description": "stream: the latest streamed target (x, y) [m]; null before one (absent for a "
                                  "path)"},
    }, ["mode", "name", "loop", "dt", "duration", "points", "t_start"]),
    "/events": _object("eiknn.Event", "lifecycle transitions, faults, control commands and notes, when they happen", {
        "kind": {"type": "string", "enum": ["transition", "fault", "info", "command"]},
        "text": {"type": "string", "description": "what happened, for a person"},
        "from_state": {"type": "string"},
        "to_state": {"type": "string"},
        "command": {"type": "string", "description": "kind command: status, arm, disarm, rearm, load, stream "
                                                     "(docs/control.md)"},
        "client": {"type": "string", "description": "kind command: who sent it (its words; Zenoh's session id "
                                                    "where Zenoh carries one)"},
        "ok": {"type": "boolean", "description": "kind command: accepted"},
        "reason": {"type": "string", "description": "kind command: why it was refused; empty when accepted"},
    }, ["kind", "text"]),
}

EXAMPLES: dict[str, dict[str, Any]] = {
    "/state": {"cycle": 1200, "t": 1.2, "s_meas": [0.021, 0.035, 0.030], "s_filt": [0.0211, 0.0349, 0.0301],
               "v_filt": [0.012, -0.020, 0.004], "p1": [6.1e6, 4.2e6, 5.0e6], "p2": [3.9e6, 5.5e6, 4.4e6]},
    "/setpoint": {"cycle": 1200, "t": 1.2, "theta": [0.35, -1.1, 0.8], "s_ref": [0.0212, 0.0348, 0.0302],
                  "v_ref": [0.012, -0.020, 0.004], "foot_desired": [0.15, -0.62]},
    "/command": {"cycle": 1200, "t": 1.2, "u": [0.8, -1.2, 0.1], "enabled": True,
                 "flow_gain_extend": [0.71, 0.74, 0.69], "flow_gain_retract": [0.73, 0.7, 0.72],
                 "velocity_offset": [0.0012, -0.0004, 0.0009], "leakage_factor": [2.1, 1.8, 2.4]},
    "/foot": {"cycle": 1200, "t": 1.2, "desired": [0.15, -0.62], "actual": [0.1502, -0.6198], "tracking": True,
              "phase": "track"},
    "/energy": {"cycle": 1200, "t": 1.2, "p_valve": [0.28, 0.31, 0.02], "p_pipe": [0.97, 1.1, 0.05],
                "p_fric": [1.6, 1.9, 0.3], "p_hyd_meas": [115.0, 98.0, 60.0], "p_drawn": [310.0, 420.0, 150.0],
                "e_valve": [0.3, 0.35, 0.02], "e_pipe": [1.1, 1.2, 0.06], "e_fric": [1.9, 2.1, 0.4],
                "e_hyd_meas": [130.0, 110.0, 70.0], "e_drawn": [260.0, 390.0, 140.0],
                "path_model_P": {"eiknn_exact": 4.1, "geometric": 5.2, "dls": 4.4, "dp": 4.0}, "path_t": 1.1},
    "/timing": {"cycle": 1200, "t": 1.2, "period_us": 1000.4, "jitter_us": 12.5, "compute_us": 180.0,
                "stages_us": {"read": 30.0, "estimate": 40.0, "ik": 60.0, "servo": 20.0, "write": 30.0},
                "overruns": 0},
    "/health": {"cycle": 1200, "t": 1.2, "state": "active", "fault": None,
                "rejected": {"stale": 0, "repeated": 0, "checksum": 1, "length": 0, "range": 0},
                "log_dropped": 0, "telemetry_dropped": 0, "fault_detail": "", "degraded": False,
                "degraded_causes": [], "spikes_rejected": [0, 2, 0], "clamped_cycles": 0, "frame_timing": "counter",
                "preview": "path",
                "following_error": 0.0001},
    "/path": {"cycle": 310, "t": 3.1, "mode": "path", "name": "table8", "source": "table8", "loop": True, "dt": 0.02,
              "duration": 0.1, "points": [[0.0, -0.6], [0.0008, -0.6002], [0.006, -0.6015], [0.0008, -0.6002],
                                          [0.0, -0.6]], "t_start": 2.4},
    "/events": {"cycle": 1200, "t": 1.2, "kind": "transition", "text": "activated by operator",
                "from_state": "inactive", "to_state": "active"},
}


def schema_bytes(channel: str) -> bytes:
    """The schema of `channel` as the bytes stored in an MCAP Schema record."""
    return json.dumps(CHANNELS[channel], separators=(",", ":")).encode()


def encode(record: dict[str, Any]) -> bytes:
    """A record as compact JSON. Non-finite floats (NaN from an IK without solution) become null: JSON has no NaN.
    numpy values are accepted (anything with ``tolist()``), plain Python values are cheaper."""
    try:
        return json.dumps(record, separators=(",", ":"), allow_nan=False, default=_plain).encode()
    except ValueError:  # rare path: only walk the record when it holds a NaN or an infinity
        return json.dumps(_finite(record), separators=(",", ":"), allow_nan=False, default=_plain).encode()


def _plain(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return _finite(value.tolist())
    raise TypeError(f"cannot log a {type(value).__name__}: records hold numbers, strings, lists and dicts")


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


_JSON_TYPES: dict[str, tuple[type, ...]] = {"number": (int, float), "integer": (int,), "string": (str,),
                                             "boolean": (bool,), "array": (list,), "object": (dict,),
                                             "null": (type(None),)}


def problems(channel: str, record: dict[str, Any]) -> list[str]:
    """What is wrong with `record` for `channel` (empty when it conforms). Checks the subset of JSON Schema used
    here (type, required, items, array length, enum, minimum); for tests and tools, not for the cycle."""
    if channel not in CHANNELS:
        return [f"unknown channel {channel!r}; channels are {', '.join(CHANNELS)}"]
    return _check(CHANNELS[channel], record, channel)


def _check(schema: dict[str, Any], value: Any, where: str) -> list[str]:
    kinds = schema.get("type")
    if kinds is not None:
        kinds = [kinds] if isinstance(kinds, str) else kinds
        ok = any(isinstance(value, _JSON_TYPES[k]) and not (k in ("number", "integer") and isinstance(value, bool))
                 for k in kinds)
        if not ok:
            return [f"{where}: expected {'/'.join(kinds)}, got {type(value).__name__}"]
    found: list[str] = []
    if "enum" in schema and value not in schema["enum"]:
        found.append(f"{where}: {value!r} is not one of {schema['enum']}")
    if "minimum" in schema and isinstance(value, int | float) and value < schema["minimum"]:
        found.append(f"{where}: {value} is below {schema['minimum']}")
    if isinstance(value, dict):
        found += [f"{where}: missing {key!r}" for key in schema.get("required", []) if key not in value]
        for key, item in value.items():
            sub = schema.get("properties", {}).get(key, schema.get("additionalProperties"))
            if isinstance(sub, dict):
                found += _check(sub, item, f"{where}.{key}")
    if isinstance(value, list):
        if not schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", len(value)):
            found.append(f"{where}: {len(value)} items, expected {schema.get('minItems')}..{schema.get('maxItems')}")
        if "items" in schema:
            for i, item in enumerate(value):
                found += _check(schema["items"], item, f"{where}[{i}]")
    return found


def markdown() -> str:
    """The field tables of every channel, as docs/telemetry.md carries them (a test keeps the page in step)."""
    lines: list[str] = []
    for channel, schema in CHANNELS.items():
        lines += [f"### `{channel}` (Zenoh key `<prefix>{channel}`)", "", schema["description"] + ".", "",
                  "| field | type | required | meaning |", "|---|---|---|---|"]
        for name, prop in schema["properties"].items():
            kind = prop.get("type", "")
            kind = " or ".join(kind) if isinstance(kind, list) else kind
            if kind == "array":
                kind = f"{prop['minItems']} numbers" if "minItems" in prop else f"list of {prop['items']['type']}s"
            if "enum" in prop:
                kind += " (" + ", ".join(prop["enum"]) + ")"
            meaning = prop.get("description", "")
            lines.append(f"| `{name}` | {kind} | {'yes' if name in schema['required'] else 'no'} | {meaning} |")
        lines += ["", "Example: `" + encode(EXAMPLES[channel]).decode() + "`", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown())
