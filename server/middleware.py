"""Access control and body limits as a pure ASGI middleware (HTTP and WebSocket alike).

With a token configured, every HTTP request and every WebSocket upgrade must carry it, as the
``nwm_token`` cookie (HttpOnly, SameSite=Strict; the page sets it through ``POST /api/auth``) or as
``Authorization: Bearer <token>`` (the Python client). Only the page itself, its static files, the
login endpoint and the liveness probe are open.
"""
from __future__ import annotations

import hmac
import json
from http.cookies import SimpleCookie

COOKIE = "nwm_token"
PUBLIC_EXACT = {"/", "/index.html", "/api/auth", "/api/health", "/favicon.ico"}
PUBLIC_PREFIX = ("/static/",)


def token_ok(scope, token: str) -> bool:
    headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer ") and hmac.compare_digest(auth[7:].strip().encode(), token.encode()):
        return True
    cookie = SimpleCookie()
    try:
        cookie.load(headers.get("cookie", ""))
    except Exception:  # noqa: BLE001
        return False
    morsel = cookie.get(COOKIE)
    return morsel is not None and hmac.compare_digest(morsel.value.encode(), token.encode())


async def _json(send, status: int, detail: str, headers=()) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                            *headers]})
    await send({"type": "http.response.body", "body": body})


class AccessMiddleware:
    def __init__(self, app, token: str | None, max_body: int):
        self.app, self.token, self.max_body = app, token, max_body

    async def __call__(self, scope, receive, send):
        kind = scope["type"]
        if kind == "websocket":
            if self.token and not token_ok(scope, self.token):
                await receive()   # the connect message
                await send({"type": "websocket.close", "code": 1008, "reason": "access token required"})
                return
            return await self.app(scope, receive, send)
        if kind != "http":
            return await self.app(scope, receive, send)
        path = scope.get("path", "")
        public = path in PUBLIC_EXACT or path.startswith(PUBLIC_PREFIX)
        if self.token and not public and not token_ok(scope, self.token):
            return await _json(send, 401, "This explorer needs its access token: enter it on the page (it is kept "
                                          "as an HttpOnly cookie) or send 'Authorization: Bearer <token>'.")
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        length = headers.get("content-length")
        if length is not None:
            try:
                too_big = int(length) > self.max_body
            except ValueError:
                return await _json(send, 400, "Content-Length is not a number.")
            if too_big:
                return await _json(send, 413, f"Request body of {length} bytes is larger than the "
                                              f"{self.max_body}-byte limit.")
            return await self.app(scope, receive, send)
        if scope.get("method") in ("POST", "PUT", "PATCH"):
            # No length given (chunked): read it here, up to the limit, then replay it to the app.
            chunks, size = [], 0
            while True:
                msg = await receive()
                if msg["type"] == "http.disconnect":
                    return
                chunk = msg.get("body", b"")
                size += len(chunk)
                if size > self.max_body:
                    return await _json(send, 413, f"Request body is larger than the {self.max_body}-byte limit.")
                chunks.append(chunk)
                if not msg.get("more_body"):
                    break
            body = b"".join(chunks)
            done = False

            async def replay():
                nonlocal done
                if not done:
                    done = True
                    return {"type": "http.request", "body": body, "more_body": False}
                return await receive()
            return await self.app(scope, replay, send)
        return await self.app(scope, receive, send)
