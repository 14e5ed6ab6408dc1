"""The wire format (openpi's msgpack numpy arrays): round trips, openpi's own encoding read
as-is, refused dtypes, sizes and shapes, malformed bytes, JPEG limits read from the header."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from vlash.core.action_space import ActionSpace
from vlash.runtime import wire
from vlash.runtime.interfaces import InferenceRequest, RTCGuidance


def test_round_trip_keeps_dtypes_shapes_and_values():
    rng = np.random.default_rng(0)
    msg = {
        "a": rng.normal(size=(2, 3)).astype(np.float32),
        "b": rng.integers(0, 255, size=(1, 4, 5, 3), dtype=np.uint8),
        "c": np.arange(5, dtype=np.int64),
        "d": np.array([True, False]),
        "e": np.float64(1.5),
        "nested": {"task": ["pick", "place"], "x": None, "n": 3, "raw": b"\x00\x01"},
    }
    out = wire.unpackb(wire.packb(msg))
    for k in "abcd":
        assert out[k].dtype == msg[k].dtype and out[k].shape == msg[k].shape
        np.testing.assert_array_equal(out[k], msg[k])
    assert out["e"] == 1.5  # np.float64 is a float: msgpack packs it as one (openpi too)
    assert out["nested"] == {"task": ["pick", "place"], "x": None, "n": 3, "raw": b"\x00\x01"}


def _openpi_pack(obj):
    """openpi-client's encoding (msgpack_numpy.pack_array), written out here so the test
    does not need that package: bytes keys, the dtype string, the shape tuple."""
    if isinstance(obj, np.ndarray):
        return {
            b"__ndarray__": True,
            b"data": obj.tobytes(),
            b"dtype": obj.dtype.str,
            b"shape": obj.shape,
        }
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    return obj


def test_openpi_encoded_messages_decode_and_ours_have_openpis_layout():
    obs = {"observation/state": np.arange(6, dtype=np.float32), "prompt": "pick", "k": np.int32(3)}
    out = wire.unpackb(msgpack.packb(obs, default=_openpi_pack))
    np.testing.assert_array_equal(out["observation/state"], obs["observation/state"])
    assert out["prompt"] == "pick" and out["k"] == 3 and out["k"].dtype == np.int32
    raw = msgpack.unpackb(
        wire.packb({"actions": np.zeros((2, 3), np.float32)}), strict_map_key=False
    )
    assert raw["actions"] == {
        b"__ndarray__": True,
        b"data": bytes(24),
        b"dtype": "<f4",
        b"shape": [2, 3],
    }


def test_request_round_trip_with_rtc():
    obs = {"observation.state": np.ones((1, 2), np.float32), "task": ["t"]}
    guide = RTCGuidance(np.zeros((1, 8, 2)), 5, 2, 4)
    req = InferenceRequest(7, 42, obs, guide)
    back = wire.decode_request(wire.unpackb(wire.packb(wire.encode_request(req))))
    assert (back.request_id, back.tick) == (7, 42)
    np.testing.assert_array_equal(back.observation["observation.state"], obs["observation.state"])
    assert back.rtc is not None and (back.rtc.num_valid, back.rtc.delay) == (5, 2)
    assert back.rtc.prev_actions.dtype == np.float64
    assert set(back.observation) == {"observation.state", "task"}


@pytest.mark.parametrize(
    "value",
    [
        np.array([object()], dtype=object),
        np.array(["a"]),
        np.zeros(2, "V4"),
        np.zeros(2, np.complex64),
    ],
)
def test_object_string_void_complex_dtypes_are_refused_on_send(value):
    with pytest.raises(wire.ProtocolError, match="not allowed"):
        wire.packb({"x": value})


def _array(dtype: str, shape, data: bytes) -> bytes:
    return msgpack.packb(
        {"x": {b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": shape}}
    )


@pytest.mark.parametrize(
    "data, match",
    [
        (_array("|O", [2], b"\0" * 16), "not allowed"),
        (_array(">f4", [2], b"\0" * 8), "not allowed"),  # big-endian
        (_array("<f4", [3], b"\0" * 8), "does not match"),
        (_array("<f4", [0, 2**62, 2**62], b""), "bad array shape"),  # D6: a product of 0
        (_array("<f4", [1] * 9, b"\0" * 4), "bad array shape"),
        (_array("<f4", [-1], b""), "bad array shape"),
        (_array("<f4", [True], b"\0" * 4), "bad array shape"),
        (b"\xc1", "not a msgpack message"),
        (msgpack.packb([1, 2]) + b"\x01", "not a msgpack message"),  # trailing bytes
        (msgpack.packb({1: 2}), "keys must be strings"),
        (msgpack.packb(msgpack.ExtType(1, b"x")), "not a msgpack message"),
        (msgpack.packb({"s": "\udcff"}, unicode_errors="surrogatepass"), "not a msgpack message"),
    ],
)
def test_malformed_bytes_raise_protocol_errors(data, match):
    with pytest.raises(wire.ProtocolError, match=match):
        wire.unpackb(data)


def test_deep_nesting_and_oversized_messages_are_refused():
    deep: object = 1
    for _ in range(100):
        deep = [deep]
    with pytest.raises(wire.ProtocolError, match="nested deeper"):
        wire.unpackb(msgpack.packb(deep))
    with pytest.raises(wire.MessageTooLarge, match="exceeds the limit"):
        wire.unpackb(b"\x00" * 100, wire.Limits(max_message_bytes=10))
    # a string header claiming more bytes than the message holds
    with pytest.raises(wire.ProtocolError):
        wire.unpackb(b"\xdb\xff\xff\xff\xff")


def test_jpeg_round_trip_is_close_and_its_size_is_read_before_decoding():
    img = np.zeros((1, 48, 64, 3), np.uint8)
    img[:, :, :32] = 200
    packed = wire.packb(wire.compress_images({"cam": img, "s": np.ones(2)}, 95))
    out = wire.unpackb(packed)
    assert isinstance(out["cam"], list) and out["cam"][0].shape == (48, 64, 3)
    frame = out["cam"][0]
    assert np.abs(frame.astype(int) - img[0].astype(int)).mean() < 3
    assert wire.jpeg_size(wire.compress_images({"c": img[0]}, 90)["c"].data) == (48, 64)
    with pytest.raises(wire.ProtocolError, match="exceeds the limit of 100"):
        wire.unpackb(packed, wire.Limits(max_image_pixels=100))


def test_a_jpeg_bomb_is_refused_from_its_header():
    """A JPEG whose header says 30000 x 30000 (900 MP): refused without decoding."""
    real = wire.compress_images({"c": np.zeros((8, 8, 3), np.uint8)}, 90)["c"].data
    i = real.index(b"\xff\xc0")
    bomb = real[: i + 5] + (30000).to_bytes(2, "big") * 2 + real[i + 9 :]
    msg = msgpack.packb({"c": {b"__jpeg__": True, b"data": bomb, b"shape": [30000, 30000, 3]}})
    with pytest.raises(wire.ProtocolError, match="30000x30000 pixels exceeds"):
        wire.unpackb(msg)


def test_action_space_round_trip_and_strictness():
    space = ActionSpace.delta(3, scale=(0.1, 0.2, 0.3), low=-1.0, high=1.0)
    assert (
        wire.action_space_from_json(wire.unpackb(wire.packb(wire.action_space_to_json(space))))
        == space
    )
    with pytest.raises(wire.ProtocolError, match="unknown field"):
        wire.action_space_from_json({**wire.action_space_to_json(space), "x": 1})
    with pytest.raises(wire.ProtocolError, match="must be an object"):
        wire.action_space_from_json([1])


def test_openpi_observations_map_to_vlash_keys_and_back():
    state, image = np.zeros(2, np.float32), np.zeros((8, 8, 3), np.uint8)
    msg = {"observation/state": state, "observation/top": image, "prompt": "pick"}
    # a policy that names its cameras (LeRobot's input_features)
    named = wire.from_openpi(msg, {}, frozenset({"observation.state", "observation.images.top"}))
    assert set(named) == {"observation.state", "observation.images.top", "task"}
    assert named["observation.images.top"].shape == (1, 8, 8, 3) and named["task"] == ["pick"]
    # one that does not (vlash's small VLA reads its cameras in key order): an image is one
    unnamed = wire.from_openpi(msg, {}, frozenset())
    assert set(unnamed) == {"observation.state", "observation.images.top", "task"}
    # a named policy's other observation/x stays a plain key; obs_map wins over the defaults
    other = wire.from_openpi(
        {"observation/wrist": image}, {}, frozenset({"observation.images.top"})
    )
    assert set(other) == {"observation.wrist"}
    mapped = wire.from_openpi({"img": image}, {"img": "observation.images.top"}, frozenset())
    assert set(mapped) == {"observation.images.top"}
    back = wire.to_openpi(named, {})
    assert (
        set(back) == set(msg)
        and back["prompt"] == "pick"
        and back["observation/top"].shape == (8, 8, 3)
    )
