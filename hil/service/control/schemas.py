"""The JSON schemas of the control interface: the requests a client sends, the replies it gets, streamed targets.

Beside the telemetry schemas (:mod:`hil.service.schemas`, whose checker and table writer this module reuses) and
the one definition of the control protocol. Keys, with the telemetry prefix (``eiknn/leg`` by default):

- ``<prefix>/control/<command>``: a Zenoh queryable per command (``status``, ``arm``, ``disarm``, ``rearm``,
  ``load``, ``stream``). The query's payload is a JSON request (may be empty for commands without arguments); the
  one reply is a JSON :data:`REPLY`.
- ``<prefix>/target``: streamed foot targets (put, JSON :data:`TARGET`), followed while the service is in stream
  mode.

docs/control.md carries the tables generated here (``python -m hil.service.control.schemas``; a test keeps the page
in step).
"""

from __future__ import annotations

import json
from typing import Any

from hil.service.schemas import _check, encode

COMMANDS = ("status", "arm", "disarm", "rearm", "load", "stream")
CONTROL = "/control"  # <prefix>/control/<command>
TARGET = "/target"  # <prefix>/target
MAX_REQUEST_BYTES = 4 * 1024 * 1024  # a CSV of ~100 000 samples; larger requests are refused unread
# built-in trajectory kinds a load may name (a CSV is sent as its content)
KINDS = ("table8", "gait", "excite", "random")

_CLIENT = {"type": "string", "description": "who sends it, for the log (e.g. user@host pid 1234); optional"}
_STATE = {"type": "string", "enum": ["starting", "inactive", "active", "fault", "stopping"],
          "description": "lifecycle state"}


def _request(title: str, description: str, properties: dict[str, Any], required: list[str]) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "description": description,
            "type": "object", "properties": {"client": _CLIENT, **properties}, "required": required}


REQUESTS: dict[str, dict[str, Any]] = {
    "status": _request("eiknn.control.Status", "the service's state; changes nothing", {}, []),
    "arm": _request("eiknn.control.Arm", "start commanding: from inactive with fresh feedback (the leg approaches "
                    "the path's start, then follows it); while holding at the end of a non-looping path, start the "
                    "loaded path", {}, []),
    "disarm": _request("eiknn.control.Disarm", "stop commanding; always accepted; valves at null within 2 periods",
                       {}, []),
    "rearm": _request("eiknn.control.Rearm", "clear a latched fault (to inactive) once its cause is gone; arm "
                      "again to move", {}, []),
    "load": _request("eiknn.control.Load", "a new foot path: CSV content (t,x,y) or a built-in kind with its "
                     "parameters; validated (workspace, HDU limits after timing) before it replaces anything; "
                     "accepted while inactive, or while holding at the end of a non-looping path", {
                         "csv": {"type": "string", "description": "the file's content: header t,x,y, then one "
                                                                  "sample per line (s, m, m)"},
                         "name": {"type": "string", "description": "the path's name (the CSV's file stem)"},
                         "kind": {"type": "string", "enum": list(KINDS),
                                  "description": "a built-in path instead of csv"},
                         "params": {"type": "object", "description": "the kind's settings as in the [trajectory] "
                                                                     "TOML section (start, end, duration, seed)"},
                         "loop": {"type": "boolean", "description": "repeat (a gait wraps around, others go back "
                                                                    "and forth); default false, true for gait"},
                     }, []),
    "stream": _request("eiknn.control.Stream", "follow streamed foot targets from <prefix>/target (from inactive: "
                       "then arm; while holding: starts at once)", {}, []),
}

TARGET_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "eiknn.control.Target",
    "description": "a streamed foot target (stream mode); a target outside the workspace is rejected and counted",
    "type": "object", "properties": {
        "x": {"type": "number", "description": "foot x [m], forward from the hip"},
        "y": {"type": "number", "description": "foot y [m], up from the hip"},
        "t": {"type": "number", "minimum": 0, "description": "seconds from its arrival by which to be there; the "
                                                             "HDU limits still cap the speed (default: as fast as "
                                                             "they allow)"},
        "seq": {"type": "integer", "minimum": 0, "description": "the sender's sequence number (for the log)"},
    }, "required": ["x", "y"]}

STATUS: dict[str, Any] = {
    "type": "object", "description": "the service as the cycle sees it", "properties": {
        "state": _STATE,
        "fault": {"type": ["string", "null"], "description": "the latched fault; null when none"},
        "fault_detail": {"type": "string"},
        "trajectory": {"type": "string", "description": "the path's name: a CSV's file stem, or the kind; "
                                                        "\"stream\" in stream mode"},
        "staged": {"type": "boolean", "description": "the path was loaded while holding: arm starts it"},
        "mode": {"type": "string", "enum": ["trajectory", "stream"]},
        "phase": {"type": "string", "enum": ["hold", "approach", "settle", "track"],
                  "description": "hold: not commanding; approach/settle: moving to the path's start; track"},
        "holding": {"type": "boolean", "description": "active and holding at the end of a non-looping path (or a "
                                                      "silent stream)"},
        "loop": {"type": "boolean"},
        "armed_by": {"type": ["string", "null"], "description": "the client whose arm is in force; null when "
                                                               "not armed"},
        "cycle": {"type": "integer", "minimum": 0},
        "targets": {"type": "object", "description": "streamed targets: received, rejected, last_rejection"},
        "plan": {"type": "object", "description": "chosen for the policy network on the path at load: start_deg "
                                                  "(null: the start network's guess) and trim (null: none; else "
                                                  "trim_segments, trim_nonzero, trim_saving: the fraction of model-P "
                                                  "energy it saves, trim_complete)"},
        "leg": {"type": ["object", "null"], "description": "the leg the service runs ([model] leg): digest (its "
                                                          "Leg.digest()), file (null: the nominal leg), "
                                                          "model_digest (the leg its model was trained on; null: "
                                                          "not recorded) and mismatch (true: trained on another "
                                                          "leg, also a warning in the service's log)"},
        "rate": {"type": ["object", "null"], "description": "hil run's start-up measurement of its own cycle "
                                                          "(hil/service/rate_check.py): rate_hz, holds (null while "
                                                          "measuring), would_hold_hz, compute_p99_us, miss_pct, "
                                                          "bare_miss_pct, cycles, allow_overrun; null: not measured"},
    }, "required": ["state", "fault", "trajectory", "mode", "armed_by"]}

REPLY: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema", "title": "eiknn.control.Reply",
    "description": "the one reply to every command", "type": "object", "properties": {
        "ok": {"type": "boolean", "description": "true: accepted (and done, for status/disarm/rearm/arm)"},
        "command": {"type": "string", "enum": list(COMMANDS)},
        "state": _STATE,
        "reason": {"type": ["string", "null"], "description": "why it was refused, for a person; null when ok"},
        "invalid": {"type": "boolean", "description": "the request itself was bad (JSON, fields, a path that "
                                                      "fails validation): the client's input, not the state"},
        "status": STATUS,
    }, "required": ["ok", "command", "state", "reason", "status"]}

EXAMPLES: dict[str, dict[str, Any]] = {
    "request load": {"client": "lab@pc pid 4242", "csv": "t,x,y\n0,0.10,-0.65\n2,0.20,-0.65\n", "name": "sweep"},
    "request load kind": {"client": "lab@pc pid 4242", "kind": "table8",
                          "params": {"start": [0.0, -0.6], "end": [0.3, -0.65], "duration": 3.0}},
    "target": {"x": 0.12, "y": -0.66, "t": 0.5, "seq": 17},
    "reply": {"ok": False, "command": "load", "state": "active",
              "reason": "the leg is moving (track of 'table8'): disarm first, or load while it holds at the end "
                        "of a non-looping path",
              "status": {"state": "active", "fault": None, "fault_detail": "", "trajectory": "table8",
                         "staged": False, "mode": "trajectory", "phase": "track", "holding": False, "loop": True,
                         "armed_by": "lab@pc pid 4242", "cycle": 5120,
                         "targets": {"received": 0, "rejected": 0, "last_rejection": ""},
                         "plan": {"start_deg": -9.9, "trim": {"trim_segments": 40, "trim_nonzero": 17,
                                                              "trim_saving": 0.031, "trim_complete": True}},
                         "leg": {"digest": "3c0e6f0a51d29b7e", "file": "/etc/eiknn-hil/leg.toml",
                                 "model_digest": "f5afe366df453064", "mismatch": True}}},
}


def problems(schema: dict[str, Any], value: Any, where: str = "request") -> list[str]:
    """What is wrong with `value` for `schema` (empty when it conforms); unknown fields of a request are named."""
    found = _check(schema, value, where)
    if isinstance(value, dict) and schema.get("properties"):
        found += [f"{where}: unknown field {key!r} (known: {', '.join(schema['properties'])})"
                  for key in value if key not in schema["properties"]]
    return found


def decode(payload: bytes | None, schema: dict[str, Any], where: str = "request") -> dict[str, Any]:
    """A request or target from its bytes (empty: {}), checked; raises ValueError with what is wrong."""
    if not payload:
        value: Any = {}
    else:
        if len(payload) > MAX_REQUEST_BYTES:
            raise ValueError(f"{where}: {len(payload)} bytes, more than {MAX_REQUEST_BYTES}")
        try:
            value = json.loads(payload)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{where}: not JSON ({exc})") from None
    found = problems(schema, value, where)
    if found:
        raise ValueError("; ".join(found))
    return value


def markdown() -> str:
    """The tables of docs/control.md."""
    lines: list[str] = []

    def table(schema: dict[str, Any]) -> None:
        lines.extend(["| field | type | required | meaning |", "|---|---|---|---|"])
        for name, prop in schema["properties"].items():
            kind = prop.get("type", "")
            kind = " or ".join(kind) if isinstance(kind, list) else kind
            if "enum" in prop:
                kind += " (" + ", ".join(prop["enum"]) + ")"
            required = "yes" if name in schema.get("required", []) else "no"
            lines.append(f"| `{name}` | {kind} | {required} | {prop.get('description', '')} |")
        lines.append("")

    for command, schema in REQUESTS.items():
        lines += [f"### `{command}` (query `<prefix>/control/{command}`)", "", schema["description"] + ".", ""]
        if len(schema["properties"]) > 1:
            table(schema)
    lines += ["### Reply (every command)", "", REPLY["description"] + ".", ""]
    table(REPLY)
    lines += ["`status`:", ""]
    table(STATUS)
    lines += ["### Target (put on `<prefix>/target`)", "", TARGET_SCHEMA["description"] + ".", ""]
    table(TARGET_SCHEMA)
    lines += ["Examples:", ""] + [f"- {name}: `{encode(value).decode()}`" for name, value in EXAMPLES.items()] + [""]
    return "\n".join(lines)


if __name__ == "__main__":
    print(markdown())
