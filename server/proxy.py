"""Reverse proxy of the viser server (HTTP + WebSocket) under ``/viser/``.

The iframe loads ``/viser/?websocket=ws://<host>/viser/ws/<workspace>``; the socket at that path is
pumped to viser's own port (echoing the ``viser-v1.1.1`` subprotocol), and the viser client behind it is
attached to the workspace. A plain ``/viser/`` page connects to ``/viser`` and gets a workspace of its own.
"""
from __future__ import annotations

import asyncio
import logging
import re

from fastapi import APIRouter, Request, WebSocket
from fastapi.responses import JSONResponse, Response
from starlette.websockets import WebSocketDisconnect

from server.schemas import ID_PATTERN

log = logging.getLogger("nwm.server.proxy")
router = APIRouter(include_in_schema=False)
SAFE_PATH = re.compile(r"^[A-Za-z0-9_./-]{0,200}$")
HOP = {"connection", "keep-alive", "transfer-encoding", "upgrade", "content-length", "content-encoding", "server",
       "date"}


def _scene(request_or_ws):
    return getattr(request_or_ws.app.state, "scene", None)


@router.get("/viser")
async def viser_redirect():
    return Response(status_code=307, headers={"location": "/viser/"})


@router.get("/viser/{path:path}")
async def viser_http(path: str, request: Request):
    scene = _scene(request)
    if scene is None:
        return JSONResponse({"detail": "the viser scene is disabled on this server (viser: false)"}, 404)
    if not SAFE_PATH.match(path) or ".." in path:
        return JSONResponse({"detail": "not found"}, 404)
    client = request.app.state.http
    # httpx decodes what it receives, so the body is passed on decoded (no content-encoding).
    upstream = await client.get(f"http://127.0.0.1:{scene.port}/{path}", headers={"accept-encoding": "identity"})
    out = {k: v for k, v in upstream.headers.items() if k.lower() not in HOP}
    return Response(content=upstream.content, status_code=upstream.status_code, headers=out)


async def _pump(websocket: WebSocket, workspace: str | None):
    import websockets
    scene = _scene(websocket)
    if scene is None:
        await websocket.close(code=1011)
        return
    requested = websocket.scope.get("subprotocols") or []
    proto = next((p for p in requested if p.startswith("viser-v")), None)
    if workspace is not None and not re.match(ID_PATTERN, workspace):
        await websocket.close(code=1008)
        return
    try:
        upstream = await websockets.connect(f"ws://127.0.0.1:{scene.port}", subprotocols=[proto] if proto else None,
                                            max_size=None, compression=None, open_timeout=10)
    except Exception as e:  # noqa: BLE001
        log.warning("viser upstream connect failed: %s", e)
        await websocket.close(code=1011)
        return
    await websocket.accept(subprotocol=proto)
    if workspace is not None:
        port = upstream.local_address[1]

        async def link():
            for _ in range(300):
                cid = scene.upstream_client_id(port)
                if cid is not None:
                    await asyncio.to_thread(scene.link, cid, workspace)
                    return
                await asyncio.sleep(0.01)
        asyncio.get_running_loop().create_task(link())

    async def down():
        async for msg in upstream:
            if isinstance(msg, bytes):
                await websocket.send_bytes(msg)
            else:
                await websocket.send_text(msg)

    async def up():
        while True:
            msg = await websocket.receive()
            if msg["type"] == "websocket.disconnect":
                return
            if msg.get("bytes") is not None:
                await upstream.send(msg["bytes"])
            elif msg.get("text") is not None:
                await upstream.send(msg["text"])

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except (WebSocketDisconnect, Exception):  # noqa: BLE001
        pass
    finally:
        for t in tasks:
            t.cancel()
        await upstream.close()
        try:
            await websocket.close()
        except Exception:  # noqa: BLE001
            pass


@router.websocket("/viser")
async def viser_ws(websocket: WebSocket):
    await _pump(websocket, None)


@router.websocket("/viser/ws/{workspace}")
async def viser_ws_workspace(websocket: WebSocket, workspace: str):
    await _pump(websocket, workspace)
