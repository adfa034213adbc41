"""A small protocol-level viser 1.1.1 client (no browser) for the tests.

Server -> client frames: [u64 inner_len][u64 zstd_len][zstd(msgpack {"messages": [...]})][pad][binary];
client -> server: msgpack(Message.as_serializable_dict()). The client sends a ViewerCameraMessage first
(the server counts a client only then) and reads until ReplayDoneMessage. Relies on viser internals:
pin viser==1.1.1.
"""
from __future__ import annotations

import time

import msgspec
import zstandard

import viser as _viser

SUBPROTOCOL = f"viser-v{_viser.__version__}"


def decode_frame(data: bytes) -> list[dict]:
    inner_len = int.from_bytes(data[0:8], "little")
    zlen = int.from_bytes(data[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(data[16:16 + zlen], max_output_size=inner_len)
    return list(msgspec.msgpack.decode(inner)["messages"])


def encode(message) -> bytes:
    return msgspec.msgpack.encode(message.as_serializable_dict())


def camera_message():
    from viser._messages import ViewerCameraMessage
    return ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 10.0), fov=1.0, near=0.01, far=100.0,
                               image_height=480, image_width=640, look_at=(0.0, 0.0, 0.0),
                               up_direction=(0.0, 0.0, 1.0))


def click_message(origin, direction):
    from viser._messages import ScenePointerMessage
    return ScenePointerMessage(event_type="click", ray_origin=tuple(map(float, origin)),
                               ray_direction=tuple(map(float, direction)), screen_pos=((0.5, 0.5),), modifier=None)


def gui_click_message(uuid: str):
    from viser._messages import GuiUpdateMessage
    return GuiUpdateMessage(uuid=uuid, updates={"value": True})


class ProtocolClient:
    """Wraps any socket with ``send_bytes(b)`` and ``receive_bytes()`` (Starlette's test websocket, or an
    adapter over ``websockets.sync``) and collects every message it receives."""

    def __init__(self, sock):
        self.sock = sock
        self.messages: list[dict] = []

    def send(self, message) -> None:
        self.sock.send_bytes(encode(message))

    def handshake(self, timeout: float = 20.0) -> list[dict]:
        self.send(camera_message())
        return self.read_until(lambda m: m.get("type") == "ReplayDoneMessage", timeout)

    def read_until(self, predicate, timeout: float = 20.0) -> list[dict]:
        end = time.time() + timeout
        while time.time() < end:
            for m in decode_frame(self.sock.receive_bytes()):
                self.messages.append(m)
                if predicate(m):
                    return self.messages
        raise TimeoutError("no matching viser message")

    def wait_names(self, names, timeout: float = 20.0) -> None:
        """Read until every scene node in ``names`` has been received."""
        want = set(names)
        if want <= self.names():
            return
        self.read_until(lambda m: want <= self.names() | {m.get("name")}, timeout)

    def of_type(self, kind: str) -> list[dict]:
        return [m for m in self.messages if m.get("type") == kind]

    def names(self) -> set[str]:
        return {m.get("name") for m in self.messages if "name" in m}
