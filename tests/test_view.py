"""`hil view`: the leg in Foxglove, checked with a real Foxglove WebSocket client (hil.view.client).

- pure: the HDU pins span exactly the drive map's lengths; the frames compose to the forward kinematics; the
  replay decimates as the telemetry publisher does; the layout file is the one hil.view.layout builds;
- processes: the demo (lockstep, paced to the wall clock, armed with hil ctl), `hil view` started after it and
  subscribed to its Zenoh telemetry, and this test's own Zenoh subscriber on the same keys: the client's foot frames
  are the forward kinematics of the joint angles of the same cycle on Zenoh (measured: of /state's filtered
  displacements; commanded: /setpoint's theta), the scene's cylinders span the pins, and its path ahead is, point
  for point, the Table-8 line the service loaded (built here from the demo's configuration) from its start before
  the arm (the view has it from its get: the service sent it before the view was there) and from the /state's time
  along it once it is followed; then the demo is SIGKILLed and `hil view LOG.mcap` serves its crashed log, and a
  finished demo log, with the same checks of the path in the log and the path ahead;
- bad input: not MCAP, a bad option, a port in use, an unreachable service (exit 2); a silent one (exit 1).
"""

from __future__ import annotations

import json
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from hil import cli
from hil.cycle.trajectory_source import build_trajectory
from hil.leg.drive import hdu_length, joint_angle
from hil.leg.kinematics import foot_position, sample_joint_box
from hil.leg.params import LEG
from hil.leg.pins import leg_points
from hil.service import schemas
from hil.service.config import DEFAULT_CONFIG, load_config
from hil.service.mcap_log import is_finished, read_log
from hil.service.telemetry import TelemetrySettings, open_session
from hil.view.client import FoxgloveClient, Received
from hil.view.layout import LAYOUT_FILE, layout_json
from hil.view.picture import AHEAD_S, DUE_SLACK, LegPicture, path_ahead
from hil.view.replay import decimated, in_log_order

REPO = Path(__file__).resolve().parents[1]
HIL = str(Path(sys.executable).with_name("hil"))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---- frames as a client sees them -----------------------------------------------------------------------------
def _rotate(q: Any, v: np.ndarray) -> np.ndarray:
    u = np.array([q.x, q.y, q.z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + q.w * v)


def frame_position(transforms: Any, frame: str, root: str = "hip") -> np.ndarray:
    """Origin of ``frame`` in ``root``, composed from the message's parent → child transforms."""
    by_child = {t.child_frame_id: t for t in transforms.transforms}
    point = np.zeros(3)
    while frame != root:
        t = by_child[frame]
        point = _rotate(t.rotation, point) + np.array([t.translation.x, t.translation.y, t.translation.z])
        frame = t.parent_frame_id
    return point


def _decoded(message: Any) -> Any:
    """An SDK message object as a client decodes it: protobuf bytes read with the schema the SDK ships."""
    schema = type(message).get_schema()
    files = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for file in files.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name)).FromString(message.encode())


# ---- pure ---------------------------------------------------------------------------------------------------
@pytest.mark.compute
def test_hdu_pins_span_the_drive_map_and_the_joints_end_at_the_foot() -> None:
    theta = sample_joint_box(2000, np.random.default_rng(1))
    points = leg_points(theta)
    span = np.linalg.norm(points.pins[..., 1, :] - points.pins[..., 0, :], axis=-1)
    np.testing.assert_allclose(span, hdu_length(theta), atol=1e-12)
    np.testing.assert_allclose(points.joints[:, 3], foot_position(theta), atol=1e-12)


@pytest.mark.compute
def test_picture_frames_compose_to_forward_kinematics_and_cylinders_span_the_pins() -> None:
    picture = LegPicture()
    state, setpoint = schemas.EXAMPLES["/state"], schemas.EXAMPLES["/setpoint"]
    stamp = 1_700_000_000_123_456_789
    out = dict(picture.update("/setpoint", setpoint, b"x", stamp))
    assert out["/setpoint"] == b"x"  # the record as it came
    commanded = _decoded(out["/tf"])
    np.testing.assert_allclose(frame_position(commanded, "commanded/foot")[:2], foot_position(setpoint["theta"]),
                               atol=1e-12)  # fmt: skip
    out = dict(picture.update("/state", state, b"y", stamp))
    theta = joint_angle(np.asarray(state["s_filt"]) + LEG.limits.L0)
    measured = _decoded(out["/tf"])
    assert measured.transforms[1].timestamp.seconds == 1_700_000_000
    assert measured.transforms[1].timestamp.nanos == 123_456_789
    np.testing.assert_allclose(frame_position(measured, "measured/foot")[:2], foot_position(theta), atol=1e-12)
    assert frame_position(measured, "hip", root="world")[2] == pytest.approx(1.0)
    check_scene(_decoded(out["/scene"]), state["s_filt"])
    assert picture.update("/state", {**state, "s_filt": [None, 0.02, 0.03]}, b"z", stamp) == [("/state", b"z")]


def check_scene(scene: Any, s_filt: list[float]) -> None:
    """The measured leg's cylinders, barrel then rod per HDU, run from the base pin to the rod pin of the pose of
    ``s_filt`` (so they span s = L0 + Δx), in line."""
    (leg,) = [e for e in scene.entities if e.id == "measured/leg"]
    assert leg.frame_id == "hip" and len(leg.cylinders) == 6 and len(leg.texts) == 3
    pins = leg_points(joint_angle(np.asarray(s_filt) + LEG.limits.L0)).pins
    for (base, tip), barrel, rod in zip(pins, leg.cylinders[0::2], leg.cylinders[1::2], strict=True):
        ends = []
        for c in (barrel, rod):
            centre = np.array([c.pose.position.x, c.pose.position.y, c.pose.position.z])
            half = _rotate(c.pose.orientation, np.array([0.0, 0.0, c.size.z / 2]))  # a cylinder runs along its z
            ends += [centre - half, centre + half]
        np.testing.assert_allclose(ends[0][:2], base, atol=1e-9)
        np.testing.assert_allclose(ends[1], ends[2], atol=1e-9)  # the rod leaves the barrel's end
        np.testing.assert_allclose(ends[3][:2], tip, atol=1e-9)
        assert abs(ends[3][2]) < 1e-12


@pytest.mark.compute
def test_path_ahead_is_the_part_of_the_path_due_next() -> None:
    points = [[0.01 * i, -0.6 - 0.001 * i] for i in range(10)]  # due at 0, 0.1, ..., 0.9 s along the path
    path = {"mode": "path", "name": "line", "loop": False, "dt": 0.1, "duration": 0.9, "points": points,
            "t_start": None}  # fmt: skip
    np.testing.assert_allclose(path_ahead(path, 5.0, horizon=0.35), points[:4])  # not followed yet: from its start
    followed = {**path, "t_start": 5.0}
    np.testing.assert_allclose(path_ahead(followed, 5.25, horizon=0.3), points[3:6])  # due 0.05, 0.15, 0.25 s
    assert path_ahead(followed, 6.0).shape == (0, 2)  # past an unlooped path's end the leg holds: nothing ahead
    looped = {**followed, "loop": True, "duration": 1.0}
    for laps in (0, 3):  # wraps around, however many laps
        np.testing.assert_allclose(path_ahead(looped, 5.75 + laps, horizon=0.3), [points[8], points[9], points[0]])


@pytest.mark.compute
def test_scene_draws_the_path_ahead_as_a_line_strip_and_a_stream_toward_its_target() -> None:
    picture = LegPicture()
    state = schemas.EXAMPLES["/state"]  # t = 1.2 s
    path = schemas.EXAMPLES["/path"]  # 5 points 0.02 s apart, looping every 0.1 s
    picture.update("/path", {**path, "t_start": state["t"] - 0.03}, b"", 1)  # 0.03 s along: the third is next
    (ahead,) = [e for e in _decoded(dict(picture.update("/state", state, b"", 1))["/scene"]).entities
                if e.id == "path/ahead"]  # fmt: skip
    (line,) = ahead.lines
    assert line.type == 0  # LINE_STRIP
    np.testing.assert_allclose([[p.x, p.y] for p in line.points], path["points"][2:] + path["points"][:2],
                               atol=1e-12)  # fmt: skip
    picture.update("/path", {"cycle": 1, "t": 1.0, "mode": "stream", "name": "stream", "loop": False, "dt": 0.01,
                             "duration": 0.0, "points": [], "t_start": None, "target": [0.1, -0.65]}, b"", 1)
    foot = schemas.EXAMPLES["/foot"]
    picture.update("/foot", foot, b"", 1)
    np.testing.assert_allclose(picture.ahead(), [foot["desired"], [0.1, -0.65]])


@pytest.mark.compute
def test_replay_decimates_as_the_telemetry_publisher() -> None:
    ms = 1_000_000
    log = {"/state": [(t * ms, {"cycle": t}) for t in range(0, 100, 10)],
           "/events": [(15 * ms, {"kind": "info", "text": "a"}), (16 * ms, {"kind": "info", "text": "b"})]}
    batches = list(decimated(in_log_order(log), rate_hz=40.0))  # 25 ms periods
    assert [end // ms for end, _ in batches] == [25, 50, 75, 100]
    assert batches[0][1] == [("/events", {"kind": "info", "text": "a"}), ("/events", {"kind": "info", "text": "b"}),
                             ("/state", {"cycle": 20})]  # fmt: skip
    assert [b[1][-1][1]["cycle"] for b in batches] == [20, 40, 70, 90]


def test_layout_file_is_the_one_the_view_builds() -> None:
    assert LAYOUT_FILE.read_text() == layout_json(), "run: .venv/bin/python -m hil.view.layout"
    text = LAYOUT_FILE.read_text()
    for topic in ("/scene", "/foot_error", "/command.u", "/state.p1", "/energy.path_model_P.eiknn_exact"):
        assert topic in text


# ---- processes ----------------------------------------------------------------------------------------------
def start_view(*args: str) -> tuple[subprocess.Popen[str], str, list[str]]:
    """`hil view` on a free port; its URL from the first line it prints."""
    proc = subprocess.Popen([HIL, "view", "--port", "0", *args], cwd=REPO, stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)  # fmt: skip
    lines: list[str] = []
    found: queue.SimpleQueue[str] = queue.SimpleQueue()

    def read() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line)
            if m := re.search(r"serving (ws://\S+?);", line):
                found.put(m.group(1))

    threading.Thread(target=read, daemon=True).start()
    try:
        return proc, found.get(timeout=60), lines
    except queue.Empty:
        proc.kill()
        raise AssertionError("hil view never said where it serves:\n" + "".join(lines)) from None


def collect(client: FoxgloveClient, done: Any, timeout: float) -> list[Received]:
    """Messages until ``done(got)``, asked twice a second (it may look at all of them), or ``timeout``."""
    got: list[Received] = []
    deadline = time.monotonic() + timeout
    while not done(got) and time.monotonic() < deadline:
        ask = time.monotonic() + 0.5
        while (left := ask - time.monotonic()) > 0:
            if (message := client.receive(left)) is not None:
                got.append(message)
    return got


def matched_frames(got: list[Received], tree: str, channel: str) -> list[tuple[dict[str, Any], np.ndarray]]:
    """(the view's record of ``channel``, the foot frame of ``tree`` in hip) published with the same stamp."""
    records = {r.log_time: r.message for r in got if r.topic == channel}
    return [(records[r.log_time], frame_position(r.message, f"{tree}/foot")[:2]) for r in got
            if r.topic == "/tf" and r.log_time in records
            and any(t.child_frame_id == f"{tree}/foot" for t in r.message.transforms)]  # fmt: skip


def check_against(pairs: list[tuple[dict[str, Any], np.ndarray]], truth: dict[int, dict[str, Any]],
                  angles: Any) -> int:  # fmt: skip
    """Each foot frame is the FK of the joint angles of the same cycle in ``truth``; how many were checked."""
    checked = 0
    for record, foot in pairs:
        if record["cycle"] in truth:
            np.testing.assert_allclose(foot, foot_position(angles(truth[record["cycle"]])), atol=1e-9)
            checked += 1
    return checked


def measured_angles(state: dict[str, Any]) -> np.ndarray:
    return joint_angle(np.asarray(state["s_filt"]) + LEG.limits.L0)


# ---- the path ahead -----------------------------------------------------------------------------------------
def check_demo_path(record: dict[str, Any]) -> None:
    """A /path record is the demo's Table-8 line (its configuration's, built here on its own): its points are the
    line's foot positions at 0, dt, 2·dt, ... to its end."""
    config = load_config(DEFAULT_CONFIG)
    foot = build_trajectory(replace(config.trajectory, kind="table8"))
    assert record["mode"] == "path" and record["name"] == "table8" and record["loop"] is False
    points = np.asarray(record["points"])
    times = np.arange(len(points)) * record["dt"]
    assert times[-1] == pytest.approx(foot.duration) == pytest.approx(record["duration"])
    np.testing.assert_allclose(points, foot.position(times), rtol=0, atol=1e-12)


def asked_path(session: Any, timeout: float = 60.0) -> dict[str, Any]:
    """The service's answer to a get on its /path key, asked until it comes (a new session sees the service's
    queryable shortly after its link is up)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        replies = [r for r in session.get("eiknn/leg/path", timeout=2) if r.ok is not None]
        if replies:
            (reply,) = replies  # one service, one answer
            return json.loads(reply.ok.payload.to_bytes())
        time.sleep(0.2)  # not a synchronisation: the next ask
    raise AssertionError(f"no answer to a get on eiknn/leg/path within {timeout:g} s")


def path_lines(got: list[Received]) -> list[tuple[float, np.ndarray]]:
    """(service time of the /state it was drawn for, the scene's path-ahead points) per scene that has the entity."""
    times = {r.log_time: r.message["t"] for r in got if r.topic == "/state"}
    out = []
    for r in got:
        if r.topic == "/scene" and r.log_time in times:
            for entity in r.message.entities:
                if entity.id == "path/ahead":  # no line: nothing ahead (the leg holds at the path's end)
                    assert len(entity.lines) <= 1 and all(line.type == 0 for line in entity.lines)  # LINE_STRIP
                    points = [[p.x, p.y] for line in entity.lines for p in line.points]
                    out.append((times[r.log_time], np.array(points).reshape(-1, 2)))
    return out


def ahead_of(record: dict[str, Any], t: float, ahead: np.ndarray) -> bool:
    """``ahead`` is, point for point, the part of ``record``'s path due from service time ``t`` for AHEAD_S (from
    its start while the path is not being followed)."""
    points, dt = np.asarray(record["points"]), record["dt"]
    tau = 0.0 if record["t_start"] is None else t - record["t_start"]
    due = np.arange(len(points)) * dt - tau
    expected = points[(due >= -DUE_SLACK) & (due <= AHEAD_S + DUE_SLACK)]
    if len(expected) < 2:  # one point is no line: the scene draws none
        expected = expected[:0]
    return expected.shape == ahead.shape and bool(np.allclose(expected, ahead, rtol=0, atol=1e-12))


def check_path_ahead(lines: list[tuple[float, np.ndarray]], records: list[dict[str, Any]]) -> tuple[int, int]:
    """Every scene's path ahead is one of the service's /path records seen from the /state's time; how many were
    drawn from the path's start (not yet followed) and how many from along it (followed)."""
    waiting = following = 0
    for t, ahead in lines:
        matches = [r for r in records if ahead_of(r, t, ahead)]
        assert matches, f"t = {t}: the scene's path ahead ({len(ahead)} points) is no part of any /path record"
        following += any(r["t_start"] is not None and t > r["t_start"] for r in matches)
        waiting += any(r["t_start"] is None for r in matches)
    return waiting, following


def replay_and_check(log_path: Path, speed: str) -> int:
    """`hil view LOG --exit-at-end` with a client subscribed: FK-true frames, one per /state batch; exit 0."""
    log = read_log(log_path)
    truth = {"/state": {r["cycle"]: r for _, r in log["/state"]},
             "/setpoint": {r["cycle"]: r for _, r in log["/setpoint"]}}
    proc, url, lines = start_view(str(log_path), "--speed", speed, "--exit-at-end")
    try:
        with FoxgloveClient(url) as client:
            client.subscribe(["/tf", "/scene", "/state", "/setpoint"])
            got = collect(client, lambda _: client.closed, 120)
        assert proc.wait(timeout=30) == 0, "".join(lines)
    finally:
        proc.kill()
    assert "end of the log" in "".join(lines)
    measured = check_against(matched_frames(got, "measured", "/state"), truth["/state"], measured_angles)
    commanded = check_against(matched_frames(got, "commanded", "/setpoint"), truth["/setpoint"],
                              lambda r: r["theta"])  # fmt: skip
    scenes = [r for r in got if r.topic == "/scene"]
    states = {r.log_time: r.message for r in got if r.topic == "/state"}
    check_scene(scenes[-1].message, states[scenes[-1].log_time]["s_filt"])
    assert measured >= 10 and commanded >= 10, (measured, commanded)
    paths = [r for _, r in log["/path"]]  # the configuration's line at start, again once the motion started on it
    for record in paths:
        check_demo_path(record)
    assert [r["t_start"] is None for r in paths][:2] == [True, False], paths
    waiting, following = check_path_ahead(path_lines(got), paths)
    assert waiting >= 1 and following >= 10, (waiting, following)
    return measured


@pytest.mark.slow
def test_live_view_of_a_running_demo_then_its_crashed_log_and_a_finished_one(tmp_path: Path) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    # lockstep paced to the wall clock, armed with hil ctl: a loaded machine slows it down but cannot fault it
    demo = subprocess.Popen([HIL, "demo", "--lockstep", "--wait-arm", "--seconds", "120", "--port", str(port),
                             "--log-dir", str(tmp_path / "rt")], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)  # fmt: skip
    view = None
    truth: dict[str, dict[int, dict[str, Any]]] = {"/state": {}, "/setpoint": {}, "/path": {}}

    def on_sample(sample: Any) -> None:
        channel = str(sample.key_expr).removeprefix("eiknn/leg")
        if channel in truth:
            record = json.loads(sample.payload.to_bytes())
            truth[channel].setdefault(record["cycle"], record)

    session = subscriber = None
    try:
        # the view starts after the service: the path it follows was sent once, at its start, before the view was
        # there; the view has it from its get (the service's queryable), this test's own get shows the same record
        up = subprocess.run([HIL, "ctl", "--connect", endpoint, "status", "--wait", "120"], cwd=REPO,
                            capture_output=True, text=True, timeout=180)  # fmt: skip
        assert up.returncode == 0, up.stdout + up.stderr
        session = open_session(TelemetrySettings(listen=(), connect=(endpoint,)))
        subscriber = session.declare_subscriber("eiknn/leg/*", on_sample)
        loaded = asked_path(session)
        check_demo_path(loaded)
        assert loaded["t_start"] is None and loaded["cycle"] == 0  # sent at its first cycle, not since
        view, url, lines = start_view("--connect", endpoint)
        deadline = time.monotonic() + 120
        while not any("receiving telemetry" in line for line in lines) and time.monotonic() < deadline:
            time.sleep(0.1)
        with FoxgloveClient(url) as client:
            client.subscribe(["/tf", "/scene", "/state", "/setpoint"])
            advertised = {c["topic"]: c for c in client.channels.values()}
            assert advertised["/tf"]["schemaName"] == "foxglove.FrameTransforms"
            assert advertised["/scene"]["schemaName"] == "foxglove.SceneUpdate"
            assert advertised["/state"]["schemaName"] == "eiknn.State"
            assert advertised["/path"]["schemaName"] == "eiknn.Path"
            before = collect(client, lambda got: len(path_lines(got)) >= 3, 60)  # inactive: the line from its start
            assert len(path_lines(before)) >= 3, "".join(lines)
            assert check_path_ahead(path_lines(before), [loaded]) == (len(path_lines(before)), 0)
            arm = subprocess.run([HIL, "ctl", "--connect", endpoint, "arm"], cwd=REPO, capture_output=True,
                                 text=True, timeout=120)  # fmt: skip
            assert arm.returncode == 0, arm.stdout + arm.stderr

            def moved(got: list[Received]) -> bool:
                """40 commanded foot frames whose cycle this test's subscriber has too, over a centimetre of path
                (a Zenoh peer that started before the demo's listener connects on its next retry), and the path
                ahead drawn from along the path, once its motion started."""
                feet = [foot for record, foot in matched_frames(got, "commanded", "/setpoint")
                        if record["cycle"] in truth["/setpoint"]]  # fmt: skip
                started = [r["t_start"] for r in truth["/path"].values() if r["t_start"] is not None]
                along = [t for t, _ in path_lines(got) if started and t > started[0] + 0.1]
                return len(feet) >= 40 and float(np.ptp(feet, axis=0).max()) > 0.01 and len(along) >= 10

            got = collect(client, moved, 120)
        assert moved(got), f"{len(got)} messages, Zenoh {len(truth['/state'])}:\n" + "".join(lines)
        time.sleep(0.2)  # not a synchronisation: the Zenoh subscriber above has the same samples; let it finish
        measured = check_against(matched_frames(got, "measured", "/state"), truth["/state"], measured_angles)
        commanded = check_against(matched_frames(got, "commanded", "/setpoint"), truth["/setpoint"],
                                  lambda r: r["theta"])  # fmt: skip
        assert measured >= 30 and commanded >= 30, (measured, commanded)
        scenes = [r for r in got if r.topic == "/scene"]
        states = {r.log_time: r.message for r in got if r.topic == "/state"}
        check_scene(scenes[-1].message, states[scenes[-1].log_time]["s_filt"])
        followed = [r for r in truth["/path"].values() if r["t_start"] is not None]
        for record in followed:
            check_demo_path(record)
        waiting, following = check_path_ahead(path_lines(got), [loaded, *followed])
        assert following >= 10, (waiting, following)
        (log_path,) = (tmp_path / "rt").glob("*.mcap")
        deadline = time.monotonic() + 30
        while log_path.stat().st_size < 20_000 and time.monotonic() < deadline:  # a few closed chunks
            time.sleep(0.1)
        demo.send_signal(signal.SIGKILL)
        demo.wait(timeout=30)
        view.send_signal(signal.SIGTERM)
        assert view.wait(timeout=30) == 0, "".join(lines)
    finally:
        if subscriber is not None:
            subscriber.undeclare()
        if session is not None:
            session.close()
        demo.kill()
        if view is not None:
            view.kill()
    assert not is_finished(log_path)  # a crashed log: read to its last complete chunk
    print(f"live: {measured} measured and {commanded} commanded foot frames checked, the path ahead in "
          f"{len(path_lines(before))} scenes before the arm and {following} along the path; crashed log: "
          f"{replay_and_check(log_path, '8')} checked")
    finished = subprocess.run([HIL, "demo", "--lockstep", "--seconds", "3", "--no-telemetry", "--log-dir",
                               str(tmp_path / "lockstep")], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert finished.returncode == 0, finished.stderr
    (log_path,) = (tmp_path / "lockstep").glob("*.mcap")
    assert is_finished(log_path)
    print(f"finished log: {replay_and_check(log_path, '3')} checked")


# ---- bad input ----------------------------------------------------------------------------------------------
def test_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a log")
    assert cli.main(["view", str(text)]) == 2
    assert cli.main(["view", str(tmp_path / "absent.mcap")]) == 2
    assert cli.main(["view", "--speed", "0", str(text)]) == 2
    assert cli.main(["view", "--connect", "nonsense", "--port", "0"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 4 and all(line.startswith("hil view: error: ") for line in err), err
    assert "not an MCAP file" in err[0] and "no such file" in err[1] and "--speed" in err[2]
    assert "tcp/127.0.0.1:7447" in err[3]


def test_a_port_in_use_and_an_unreachable_service_are_bad_input_a_silent_one_a_runtime_failure(
        capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert cli.main(["view", "--port", str(port), "--connect", f"tcp/127.0.0.1:{free_port()}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"port {port} is in use" in err[0] and "--port" in err[0], err
    nobody = f"tcp/127.0.0.1:{free_port()}"
    assert cli.main(["view", "--port", "0", "--connect", nobody, "--timeout", "0.5"]) == 2
    err = [line for line in capsys.readouterr().err.strip().splitlines() if "error" in line]
    assert len(err) == 1 and f"no Zenoh peer at {nobody}" in err[0] and "--connect" in err[0], err
    # a Zenoh node is there but publishes nothing (a service gone quiet, or another prefix): a runtime failure
    listening = f"tcp/127.0.0.1:{free_port()}"
    with open_session(TelemetrySettings(listen=(listening,))):
        assert cli.main(["view", "--port", "0", "--connect", listening, "--timeout", "2"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert "no telemetry from" in err[-1] and "eiknn/leg" in err[-1], err
