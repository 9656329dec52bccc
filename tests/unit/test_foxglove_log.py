"""Foxglove views and the live server: geometry of the views, log formats, `--live` addresses, slow viewers."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
import websockets.sync.client
from mcap.writer import CompressionType, Writer

from tools.logs.foxglove_scene import (
    FORCE_SCALE_M_PER_N,
    arrow_geometry,
    cone_geometry,
    force_arrow,
    friction_cone,
    rotation_between,
    short_link,
)
from tools.logs.live import LiveAddress, LiveError, parse_live
from tools.logs.mcap_log import LogFormatError, McapRecorder, load_topics, log_info, read_log


def test_parse_live_addresses():
    assert parse_live("8765") == LiveAddress("127.0.0.1", 8765)  # loopback unless a host is given
    assert parse_live("0.0.0.0:9000") == LiveAddress("0.0.0.0", 9000)
    assert parse_live("[::1]:0") == LiveAddress("::1", 0)
    assert str(LiveAddress("::1", 5)) == "ws://[::1]:5"
    for bad in ("", "host:", "x:abc", "70000", "-1"):
        with pytest.raises(LiveError):
            parse_live(bad)


def _quat_apply(q, v):
    w, x, y, z = q
    r = np.array([x, y, z])
    return v + 2 * np.cross(r, np.cross(r, v) + w * v)


def test_rotation_between_takes_a_to_b():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a, b = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
        np.testing.assert_allclose(_quat_apply(rotation_between(a, b), a), b, atol=1e-9)
    x = np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(_quat_apply(rotation_between(x, -x), x), -x, atol=1e-9)


def test_force_arrow_ends_at_the_contact_point():
    point, force = np.array([0.1, 0.2, 0.3]), np.array([0.0, 2.0, 0.0])
    tail, rotation, length = arrow_geometry(point, force)
    direction = _quat_apply(rotation, np.array([1.0, 0.0, 0.0]))
    np.testing.assert_allclose(direction, [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(tail + direction * length, point, atol=1e-12)
    assert length == pytest.approx(2.0 * FORCE_SCALE_M_PER_N)
    assert arrow_geometry(point, np.zeros(3)) is None and force_arrow(point, np.zeros(3), "sensed") is None
    assert force_arrow(point, force, "sensed") is not None


def test_friction_cone_opens_away_from_the_object():
    point, normal = np.zeros(3), np.array([0.0, 0.0, 1.0])  # the hand pushes along +z
    centre, rotation, diameter, height = cone_geometry(point, normal, 0.5)
    axis = _quat_apply(rotation, np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(axis, [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(centre - 0.5 * height * axis, point, atol=1e-12)  # apex (−z end) at the contact
    assert diameter / 2 == pytest.approx(0.5 * height)  # radius / height = μ
    friction_cone(point, normal, 0.5)


def test_short_link_names():
    assert [short_link(f"leap/{f}_ds") for f in ("if", "mf", "rf", "th")] == ["index", "middle", "ring", "thumb"]
    assert short_link("allegro/link_3.0_tip") == "link_3.0_tip"


def test_format_2_log_reads_like_format_1(tmp_path):
    path = tmp_path / "new.mcap"
    with McapRecorder(path) as rec:
        rec.record("/arm/state", 0.5, {"names": ["a"], "position": [1.0], "velocity": [0.0], "effort": [0.0]})
    info = log_info(path)
    assert info["format"] == "2" and info["channels"] == {"/arm/state": 1}
    assert load_topics(path)["/arm/state"][0].message["position"] == [1.0]


def test_foreign_and_compressed_logs_are_refused_clearly(tmp_path):
    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile="", library="someone else")
        schema = w.register_schema("pkg.Msg", "protobuf", b"")
        channel = w.register_channel("/x", "protobuf", schema)
        w.add_message(channel, log_time=1, data=b"\x08\x01", publish_time=1)
        w.finish()
    with pytest.raises(LogFormatError, match="no JSON channels"):
        list(read_log(foreign))
    with pytest.raises(LogFormatError, match="not a coorgrasp run log"):
        log_info(foreign)


def test_compressed_logs_without_their_codec_are_refused_clearly(tmp_path, monkeypatch):
    """E.g. a log re-saved by Foxglove (compressed chunks) on a machine without that codec's package."""
    import mcap.stream_reader

    compressed = tmp_path / "lz4.mcap"
    with open(compressed, "wb") as f:
        w = Writer(f, compression=CompressionType.LZ4, use_chunking=True)
        w.start(profile="", library="coorgrasp")
        channel = w.register_channel("/x", "json", w.register_schema("s", "jsonschema", b"{}"))
        w.add_message(channel, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    assert [r.topic for r in read_log(compressed)] == ["/x"]
    monkeypatch.setattr(mcap.stream_reader, "lz4", None)
    with pytest.raises(LogFormatError, match="compressed"):
        list(read_log(compressed))


def _subscribe_all(ws) -> None:
    ws.recv(timeout=5)  # serverInfo
    advertised = json.loads(ws.recv(timeout=5))
    subscriptions = [{"id": i, "channelId": c["id"]} for i, c in enumerate(advertised["channels"])]
    ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))


def _record_burst(rec: McapRecorder, n: int) -> np.ndarray:
    payload = {"names": ["j"] * 20, "position": list(np.linspace(0, 1, 20)), "velocity": [0.0] * 20, "effort": [0.0]}
    times = np.empty(n)
    for i in range(n):
        started = time.perf_counter()
        rec.record("/arm/state", i * 1e-3, payload)
        times[i] = time.perf_counter() - started
    return times


def test_stalled_and_vanished_viewers_never_hold_up_the_recorder(tmp_path):
    """A viewer that stops reading and one that disappears mid-stream: every record() stays fast, the log complete."""
    n = 10000
    with McapRecorder(tmp_path / "alone.mcap") as rec:
        alone = _record_burst(rec, n)
    path = tmp_path / "viewed.mcap"
    options = {"subprotocols": ["foxglove.websocket.v1"], "ping_interval": None, "close_timeout": 0.5}
    with McapRecorder(path, live=LiveAddress("127.0.0.1", 0)) as rec:
        url = f"ws://127.0.0.1:{rec.live.port}"
        with (
            websockets.sync.client.connect(url, max_queue=1, **options) as stalled,
            websockets.sync.client.connect(url, **options) as vanishing,
        ):
            _subscribe_all(stalled)  # …and never reads again
            _subscribe_all(vanishing)
            time.sleep(0.5)
            viewed = _record_burst(rec, n // 2)
            vanishing.socket.close()  # gone without a close frame
            viewed = np.concatenate([viewed, _record_burst(rec, n // 2)])
    assert log_info(path)["channels"]["/arm/state"] == n
    # The viewers cost the recorder nothing noticeable: the same median, and no record() ever waits on a viewer
    # (a send that blocked on the stalled one would wait for as long as it stalls; the bound leaves room for a
    # loaded machine's pauses, which the median ignores).
    assert np.median(viewed) < 3 * np.median(alone) + 20e-6
    assert viewed.max() < 0.5


def test_example_layout_is_the_generated_one_and_uses_written_fields():
    from pathlib import Path

    from tools.logs.foxglove_scene import SCALARS_SCHEMA, TOPICS
    from tools.logs.layout import layout_json

    example = Path(__file__).resolve().parents[2] / "examples" / "foxglove_layout.json"
    assert example.read_text() == layout_json(), "regenerate: python -m tools.logs.layout examples/foxglove_layout.json"
    text = layout_json()
    for field in ("normal_force", "normal_force_desired", "balance", "balance_threshold", "f_des", "phase"):
        assert f"/controller/scalars.{field}" in text and field in SCALARS_SCHEMA["properties"]
    for topic in json.loads(text)["content"]["items"][0]["content"]["config"]["topics"]:
        assert topic in TOPICS


def test_a_failing_view_never_ends_the_run(tmp_path):
    """A record the views cannot digest stops the views (noted in the log), never the recording."""
    from tools.logs.foxglove_scene import robot_scene
    from tools.logs.mcap_log import KNOWN_TOPICS

    path = tmp_path / "log.mcap"
    names = ("shoulder_pan_joint",)
    with McapRecorder(path, scene=robot_scene("leap", "ur5e", names, "leap/palm")) as rec:
        rec.scene._log_tf = None  # a bug in the views
        rec.record("/hand/state", 0.0, {"names": list(names), "position": [0.1], "velocity": [0.0], "effort": [0.0]})
        rec.record("/hand/state", 0.1, {"names": list(names), "position": [0.2], "velocity": [0.0], "effort": [0.0]})
    channels = log_info(path)["channels"]
    assert channels["/hand/state"] == 2 and channels["/log/views_error"] == 1
    assert "/log/views_error" not in KNOWN_TOPICS
