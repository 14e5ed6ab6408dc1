"""The wire format: round trips, refused dtypes, size limits, malformed bodies."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from vlash.core.action_space import ActionSpace
from vlash.runtime import wire
from vlash.runtime.interfaces import InferenceRequest, RTCGuidance


def body(pieces) -> bytes:
    return b"".join(bytes(p) for p in pieces)[8:]


def test_round_trip_keeps_dtypes_shapes_and_values():
    rng = np.random.default_rng(0)
    msg = {
        "type": "infer",
        "a": rng.normal(size=(2, 3)).astype(np.float32),
        "b": rng.integers(0, 255, size=(1, 4, 5, 3), dtype=np.uint8),
        "c": np.arange(5, dtype=np.int64),
        "d": np.array([True, False]),
        "e": np.float64(1.5),
        "nested": {"task": ["pick", "place"], "x": None, "n": 3},
    }
    out = wire.decode_body(body(wire.encode(msg)))
    for k in "abcd":
        assert out[k].dtype == msg[k].dtype and out[k].shape == msg[k].shape
        np.testing.assert_array_equal(out[k], msg[k])
    assert out["e"].shape == () and float(out["e"]) == 1.5
    assert out["nested"] == {"task": ["pick", "place"], "x": None, "n": 3}


def test_request_round_trip_with_rtc():
    obs = {"observation.state": np.ones((1, 2), np.float32), "task": ["t"]}
    guide = RTCGuidance(np.zeros((1, 8, 2)), 5, 2, 4)
    req = InferenceRequest(7, 42, obs, guide)
    back = wire.decode_request(wire.decode_body(body(wire.encode(wire.encode_request(req)))))
    assert (back.request_id, back.tick) == (7, 42)
    np.testing.assert_array_equal(back.observation["observation.state"], obs["observation.state"])
    assert back.rtc is not None and (back.rtc.num_valid, back.rtc.delay) == (5, 2)
    assert back.rtc.prev_actions.dtype == np.float64


@pytest.mark.parametrize(
    "value", [np.array([object()], dtype=object), np.array(["a"]), np.zeros(2, "V4")]
)
def test_object_string_and_void_dtypes_are_refused_on_send(value):
    with pytest.raises(wire.ProtocolError, match="not allowed"):
        wire.encode({"type": "infer", "x": value})


def test_object_dtype_in_a_received_header_is_refused():
    good = body(wire.encode({"type": "infer", "x": np.zeros(8, np.uint8)}))
    bad = good.replace(b'"|u1"', b'"|O1"')
    assert bad != good
    with pytest.raises(wire.ProtocolError, match="not allowed"):
        wire.decode_body(bad)


@pytest.mark.parametrize(
    "mutate",
    [
        lambda b: b[:3],  # shorter than its header length
        lambda b: b[:-1],  # buffers do not fill the frame
        lambda b: b[:4] + b"{not json" + b[13:],
        lambda b: b.replace(b'"shape":[8]', b'"shape":[9]'),  # shape vs bytes
        lambda b: b.replace(b'"__nd__":0', b'"__nd__":3'),  # no such buffer
    ],
)
def test_malformed_bodies_raise_protocol_errors(mutate):
    good = body(wire.encode({"type": "infer", "x": np.zeros(8, np.uint8)}))
    with pytest.raises(wire.ProtocolError):
        wire.decode_body(mutate(good))


def test_an_oversized_frame_is_refused_before_its_body_is_read():
    a, b = socket.socketpair()
    try:
        pieces = wire.encode({"type": "infer", "x": np.zeros(4096, np.uint8)})
        a.sendall(b"".join(bytes(p) for p in pieces)[:8])  # the length only, no body
        with pytest.raises(wire.MessageTooLarge, match="exceeds the limit"):
            wire.recv(b, max_bytes=1024)
    finally:
        a.close()
        b.close()


def test_bad_magic_is_refused():
    a, b = socket.socketpair()
    try:
        a.sendall(b"GET / HTTP/1.1\r\n\r\n")
        with pytest.raises(wire.ProtocolError, match="magic"):
            wire.recv(b, max_bytes=1024)
    finally:
        a.close()
        b.close()


def test_jpeg_round_trip_is_close():
    img = np.zeros((1, 32, 32, 3), np.uint8)
    img[:, 8:24, 8:24] = (200, 40, 10)
    pieces = wire.encode({"type": "infer", "img": img}, jpeg_quality=95)
    out = wire.decode_body(body(pieces))["img"]
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.abs(out.astype(int) - img).mean() < 4
    assert wire.frame_bytes(pieces) < img.nbytes


def test_action_space_round_trip_and_strictness():
    space = ActionSpace.absolute(3)
    assert wire.action_space_from_json(wire.action_space_to_json(space)) == space
    with pytest.raises(wire.ProtocolError):
        wire.action_space_from_json({"kinds": ["nope"], "state_dim": 1, "state_source": [0]})
    with pytest.raises(wire.ProtocolError, match="unknown field"):
        wire.action_space_from_json({**wire.action_space_to_json(space), "evil": 1})
