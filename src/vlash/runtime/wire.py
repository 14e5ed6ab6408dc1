"""The wire format of `vlash serve` / `vlash run --server`: openpi's websocket policy protocol.

Every message is one binary WebSocket frame holding msgpack; numpy arrays travel as openpi's
``{"__ndarray__": True, "data": <bytes>, "dtype": "<f4", "shape": [...]}`` (and scalars as
``{"__npgeneric__": True, ...}``), so a stock `openpi-client` and vlash talk to each other
unchanged. No pickle anywhere: the decoder is strict and builds only dicts, lists, scalars,
strings, bytes and numeric / bool arrays. It refuses object / void / string dtypes and big-endian
ones, a shape that does not match its bytes, more than `MAX_NDIM` dimensions, a dimension
over `MAX_DIM`, and (via msgpack's own limits) containers or strings longer than the message.
msgpack integers are 64-bit by construction, and the nesting is bounded (`MAX_DEPTH`).

vlash's extensions are keys the openpi side ignores:

- the server's first frame (openpi's metadata) carries ``vlash_protocol`` and ``policy``
  (the handshake: chunk size, action space, trained offsets, features);
- a vlash request carries ``vlash: {"request_id", "tick", "rtc"}`` beside its (batched)
  observation keys; an openpi request is one unbatched observation;
- a reply is ``{"actions": ..., "server_timing": {...}}`` (openpi's) plus, for vlash,
  ``vlash: {"request_id", "compute_s", "stages", "error"}``;
- images may travel as JPEG (``{"__jpeg__": True, "data", "shape"}``, vlash clients only):
  the size in the JPEG's own header is checked against the limit before anything is decoded.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import msgpack
import numpy as np

from vlash.core.action_space import ActionSpace
from vlash.runtime.interfaces import PREFIX_USES, InferenceRequest, RTCGuidance

PROTOCOL_VERSION = 2
"""vlash's extension version (1 was the length-prefixed TCP framing before WebSocket)."""
DEFAULT_MAX_MESSAGE_BYTES = 32 * 1024 * 1024
"""32 MiB: several full-size camera frames as raw uint8, far above what a request needs."""
MAX_NDIM = 8
MAX_DIM = 1 << 31
MAX_DEPTH = 32
ALLOWED_DTYPES = frozenset(
    np.dtype(t).str
    for t in ("bool", "u1", "i1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8", "<f2", "<f4", "<f8")
)
"""Little-endian numeric dtypes (and bool); everything else is refused."""
EXTENSION_KEY = "vlash"


class ProtocolError(ValueError):
    """A message that does not follow the protocol (malformed, oversized, refused dtype)."""


class MessageTooLarge(ProtocolError):
    pass


@dataclass(frozen=True)
class Limits:
    """What a decoder accepts: the message size, and per image its pixel count (H x W)."""

    max_message_bytes: int = DEFAULT_MAX_MESSAGE_BYTES
    max_image_pixels: int = 4096 * 4096


# ---- encoding -----------------------------------------------------------------------------


def _array_dtype(arr: np.ndarray | np.generic) -> np.dtype:
    dt = arr.dtype
    if dt.kind in "OVSUMmc" or dt.fields is not None or dt.hasobject:
        raise ProtocolError(f"dtype {dt} is not allowed on the wire (numeric or bool only)")
    dt = dt.newbyteorder("<") if dt.byteorder == ">" else dt
    if dt.str not in ALLOWED_DTYPES:
        raise ProtocolError(f"dtype {dt} is not allowed on the wire (numeric or bool only)")
    return dt


def _default(obj: Any) -> Any:
    """msgpack's hook for what it cannot pack itself: numpy arrays and scalars (openpi's form)."""
    if isinstance(obj, np.ndarray):
        dt = _array_dtype(obj)
        arr = np.require(obj, dtype=dt, requirements="C")
        return {b"__ndarray__": True, b"data": arr.tobytes(), b"dtype": dt.str, b"shape": arr.shape}
    if isinstance(obj, np.generic):
        dt = _array_dtype(obj)
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": dt.str}
    if isinstance(obj, JPEG):
        return {b"__jpeg__": True, b"data": obj.data, b"shape": list(obj.shape)}
    raise ProtocolError(f"type {type(obj).__name__} cannot be sent")


def packb(message: Any) -> bytes:
    """`message` as one msgpack frame; ProtocolError for anything the wire does not carry."""
    try:
        return msgpack.packb(message, default=_default, use_bin_type=True, strict_types=False)
    except ProtocolError:
        raise
    except (TypeError, ValueError, OverflowError) as e:
        raise ProtocolError(f"cannot encode: {e}") from None


@dataclass(frozen=True)
class JPEG:
    """A camera frame to send JPEG-compressed (vlash clients only; see `compress_images`)."""

    data: bytes
    shape: tuple[int, ...]


def compress_images(observation: Mapping[str, Any], quality: int) -> dict[str, Any]:
    """uint8 H x W x 3 (or B x H x W x 3, one JPEG each) camera frames as JPEG."""
    import cv2  # optional: only a client that asks for JPEG needs OpenCV

    out: dict[str, Any] = {}
    for k, v in observation.items():
        if (
            isinstance(v, np.ndarray)
            and v.dtype == np.uint8
            and v.ndim in (3, 4)
            and v.shape[-1] == 3
        ):
            frames = v if v.ndim == 4 else v[None]
            datas = []
            for f in frames:
                ok, data = cv2.imencode(
                    ".jpg", np.ascontiguousarray(f[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, quality]
                )
                if not ok:
                    raise ProtocolError("JPEG encoding failed")
                datas.append(JPEG(data.tobytes(), tuple(f.shape)))
            out[k] = datas if v.ndim == 4 else datas[0]
        else:
            out[k] = v
    return out


# ---- decoding -----------------------------------------------------------------------------


def _key(obj: Mapping[Any, Any], name: str) -> Any:
    v = obj.get(name.encode())
    return obj.get(name) if v is None else v


def _shape(raw: Any) -> tuple[int, ...]:
    if (
        not isinstance(raw, list | tuple)
        or len(raw) > MAX_NDIM
        or not all(
            isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= MAX_DIM for s in raw
        )
    ):
        raise ProtocolError(f"bad array shape {raw!r}")
    return tuple(raw)


def _dtype(raw: Any) -> np.dtype:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    if not isinstance(raw, str) or raw not in ALLOWED_DTYPES:
        raise ProtocolError(f"dtype {raw!r} is not allowed (little-endian numeric or bool only)")
    return np.dtype(raw)


def _decode_ndarray(obj: Mapping[Any, Any]) -> np.ndarray:
    dt, shape, data = _dtype(_key(obj, "dtype")), _shape(_key(obj, "shape")), _key(obj, "data")
    if not isinstance(data, bytes):
        raise ProtocolError("array data must be bytes")
    if math.prod(shape) * dt.itemsize != len(data):
        raise ProtocolError(f"array of {dt.str} {list(shape)} does not match its {len(data)} bytes")
    return np.frombuffer(data, dtype=dt).reshape(shape).copy()


def _decode_npgeneric(obj: Mapping[Any, Any]) -> np.generic:
    dt, data = _dtype(_key(obj, "dtype")), _key(obj, "data")
    if not isinstance(data, bool | int | float):
        raise ProtocolError("numpy scalar data must be a number")
    try:
        return dt.type(data)
    except (OverflowError, ValueError) as e:
        raise ProtocolError(f"numpy scalar: {e}") from None


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(height, width) from a JPEG's start-of-frame header, without decoding it."""
    i, n = 2, len(data)
    if data[:2] != b"\xff\xd8":
        raise ProtocolError("not a JPEG (no start-of-image marker)")
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise ProtocolError("malformed JPEG header")
        marker = data[i + 1]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if i + 9 > n:
                break
            return int.from_bytes(data[i + 5 : i + 7], "big"), int.from_bytes(
                data[i + 7 : i + 9], "big"
            )
        i += 2 + length
    raise ProtocolError("JPEG without a frame header")


def _decode_jpeg(obj: Mapping[Any, Any], limits: Limits) -> np.ndarray:
    import cv2

    data, shape = _key(obj, "data"), _shape(_key(obj, "shape"))
    if not isinstance(data, bytes) or len(shape) != 3 or shape[2] != 3:
        raise ProtocolError("a JPEG needs bytes data and an H x W x 3 shape")
    h, w = jpeg_size(data)
    if h * w > limits.max_image_pixels:
        raise ProtocolError(
            f"JPEG of {h}x{w} pixels exceeds the limit of {limits.max_image_pixels}"
        )
    if (h, w) != shape[:2]:
        raise ProtocolError(f"JPEG of {h}x{w}, the message says {shape[0]}x{shape[1]}")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.shape != shape:
        raise ProtocolError("a JPEG image could not be decoded")
    return np.ascontiguousarray(img[..., ::-1])


def _hook(limits: Limits):
    def hook(obj: dict[Any, Any]) -> Any:
        if _key(obj, "__ndarray__") is True:
            return _decode_ndarray(obj)
        if _key(obj, "__npgeneric__") is True:
            return _decode_npgeneric(obj)
        if _key(obj, "__jpeg__") is True:
            return _decode_jpeg(obj, limits)
        for k in obj:
            if not isinstance(k, str):
                raise ProtocolError(f"mapping keys must be strings, got {type(k).__name__}")
        return obj

    return hook


def _depth(value: Any, depth: int = 0) -> None:
    if depth > MAX_DEPTH:
        raise ProtocolError(f"message nested deeper than {MAX_DEPTH}")
    if isinstance(value, dict):
        for v in value.values():
            _depth(v, depth + 1)
    elif isinstance(value, list):
        for v in value:
            _depth(v, depth + 1)


def unpackb(data: bytes | bytearray | memoryview, limits: Limits = Limits()) -> Any:
    """One frame decoded; ProtocolError for anything malformed or over a limit."""
    if len(data) > limits.max_message_bytes:
        raise MessageTooLarge(
            f"message of {len(data)} bytes exceeds the limit of {limits.max_message_bytes}"
        )
    n = len(data)
    try:
        out = msgpack.unpackb(
            data,
            object_hook=_hook(limits),
            raw=False,
            strict_map_key=False,
            use_list=True,
            max_str_len=n,
            max_bin_len=n,
            max_array_len=n,
            max_map_len=n,
            max_ext_len=0,
        )
    except ProtocolError:
        raise
    except RecursionError:
        raise ProtocolError(f"message nested deeper than {MAX_DEPTH}") from None
    except Exception as e:  # msgpack's ExtraData, FormatError, StackError, UnicodeDecodeError, ...
        raise ProtocolError(f"not a msgpack message: {type(e).__name__}: {e}") from None
    _depth(out)
    return out


# ---- requests and replies ---------------------------------------------------------------


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def encode_request(
    req: InferenceRequest, observation: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """A vlash request: the (batched) observation keys, and the extension (`observation`
    replaces the request's, e.g. with resized or JPEG images)."""
    rtc = None
    if req.rtc is not None:
        rtc = {
            "prev_actions": np.asarray(req.rtc.prev_actions),
            "num_valid": int(req.rtc.num_valid),
            "delay": int(req.rtc.delay),
            "execution_horizon": int(req.rtc.execution_horizon),
            "use": str(req.rtc.use),
        }
    obs = dict(req.observation if observation is None else observation)
    if EXTENSION_KEY in obs:
        raise ProtocolError(f"the observation key {EXTENSION_KEY!r} is reserved")
    obs[EXTENSION_KEY] = {"request_id": int(req.request_id), "tick": int(req.tick), "rtc": rtc}
    return obs


def _batch(value: Any) -> Any:
    """A list of same-shaped decoded JPEG frames (`compress_images` of a batch) as one array."""
    if (
        isinstance(value, list)
        and value
        and all(isinstance(v, np.ndarray) and v.ndim == 3 for v in value)
        and len({v.shape for v in value}) == 1
    ):
        return np.stack(value)
    return value


def decode_request(msg: Any) -> InferenceRequest:
    """A vlash request (a map with the ``vlash`` extension) as the InferenceRequest a local
    worker would get."""
    if not isinstance(msg, dict):
        raise ProtocolError("a request must be a map")
    ext = msg.get(EXTENSION_KEY)
    if not isinstance(ext, dict):
        raise ProtocolError("not a vlash request (no 'vlash' extension)")
    rid, tick = ext.get("request_id"), ext.get("tick")
    if not (_int(rid) and _int(tick)):
        raise ProtocolError("request_id and tick must be integers")
    obs = {k: _batch(v) for k, v in msg.items() if k != EXTENSION_KEY}
    if not obs:
        raise ProtocolError("the observation is empty")
    rtc = ext.get("rtc")
    guide = None
    if rtc is not None:
        keys = {"prev_actions", "num_valid", "delay", "execution_horizon"}
        if not isinstance(rtc, dict) or not keys <= set(rtc) <= keys | {"use"}:
            raise ProtocolError("bad rtc guidance")
        prev = rtc["prev_actions"]
        ints = [rtc["num_valid"], rtc["delay"], rtc["execution_horizon"]]
        use = rtc.get("use", "guidance")
        if not isinstance(prev, np.ndarray) or not all(map(_int, ints)) or use not in PREFIX_USES:
            raise ProtocolError("bad rtc guidance")
        guide = RTCGuidance(prev, ints[0], ints[1], ints[2], use=use)
    assert isinstance(rid, int) and isinstance(tick, int)
    return InferenceRequest(rid, tick, obs, guide)


# ---- openpi's observation names ------------------------------------------------------------


def default_openpi_key(key: str) -> str:
    """vlash's (LeRobot's) observation key as openpi's examples name it."""
    if key == "task":
        return "prompt"
    if key.startswith("observation.images."):
        return "observation/" + key.removeprefix("observation.images.")
    return key.replace(".", "/", 1) if key.startswith("observation.") else key


def to_openpi(observation: Mapping[str, Any], obs_map: Mapping[str, str]) -> dict[str, Any]:
    """A batch-of-one vlash observation as one unbatched openpi observation (`obs_map`:
    vlash key -> openpi key, else `default_openpi_key`)."""
    out: dict[str, Any] = {}
    for k, v in observation.items():
        name = obs_map.get(k, default_openpi_key(k))
        if isinstance(v, np.ndarray):
            if v.ndim == 0 or v.shape[0] != 1:
                raise ProtocolError(
                    f"{k}: an openpi server takes one observation, got batch {v.shape[:1]}"
                )
            out[name] = v[0]
        elif isinstance(v, list | tuple) and len(v) == 1:
            out[name] = v[0]
        else:
            out[name] = v
    return out


def from_openpi(
    msg: Mapping[str, Any], obs_map: Mapping[str, str], input_keys: frozenset[str]
) -> dict[str, Any]:
    """One unbatched openpi observation as a batch-of-one vlash observation (`obs_map`:
    openpi key -> vlash key; else ``prompt`` -> ``task``, ``observation/x`` ->
    ``observation.images.x`` when the policy reads that camera (`input_keys`) or, for a
    policy that does not name its cameras, when the value is an H x W x 3 uint8 image;
    else ``observation.x``)."""
    out: dict[str, Any] = {}
    for k, v in msg.items():
        name = obs_map.get(k)
        if name is None:
            if k == "prompt":
                name = "task"
            elif k.startswith("observation/"):
                rest = k.removeprefix("observation/").replace("/", ".")
                camera = f"observation.images.{rest}"
                image = isinstance(v, np.ndarray) and v.dtype == np.uint8 and v.ndim == 3
                named = any(key.startswith("observation.images.") for key in input_keys)
                is_camera = camera in input_keys or (image and not named)
                name = camera if is_camera else f"observation.{rest}"
            else:
                name = k
        if isinstance(v, np.ndarray):
            out[name] = v[None]
        elif isinstance(v, str):
            out[name] = [v]
        else:
            out[name] = v
    return out


# ---- metadata -----------------------------------------------------------------------------


def action_space_to_json(space: ActionSpace) -> dict[str, Any]:
    """Lists, not tuples: what a decoded message holds, so metadata compares equal after a
    round trip."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(space).items()}


def action_space_from_json(data: Any) -> ActionSpace:
    """Strict: a ProtocolError naming the problem for anything that is not an ActionSpace."""
    if not isinstance(data, dict):
        raise ProtocolError(f"action_space must be an object, got {type(data).__name__}")
    fields = {
        "kinds",
        "state_dim",
        "state_source",
        "scale",
        "low",
        "high",
        "hold",
        "gain",
        "max_step",
    }
    unknown = sorted(set(data) - fields)
    if unknown:
        raise ProtocolError(f"action_space: unknown field(s) {unknown}")

    def tup(name: str, optional: bool) -> tuple[Any, ...] | None:
        v = data.get(name)
        if v is None and optional:
            return None
        if not isinstance(v, list | tuple):
            raise ProtocolError(f"action_space.{name} must be a list")
        return tuple(v)

    try:
        return ActionSpace(
            kinds=tup("kinds", False),  # type: ignore[arg-type]
            state_dim=int(data["state_dim"]),
            state_source=tup("state_source", False),  # type: ignore[arg-type]
            scale=tup("scale", True),
            low=tup("low", True),
            high=tup("high", True),
            hold=tup("hold", True),
            gain=tup("gain", True),
            max_step=tup("max_step", True),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise ProtocolError(f"action_space: {e}") from None
