"""The access token: the page posts it once; it comes back as an HttpOnly, SameSite=Strict cookie."""
import hmac

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from server import responses as R
from server.middleware import COOKIE, token_ok
from server.schemas import AuthBody

router = APIRouter(prefix="/api", tags=["auth"])


@router.get("/auth", response_model=R.AuthState, summary="Whether this browser is authorised (and whether a token is needed)")
def auth_state(request: Request):
    token = request.app.state.settings.token
    return {"token_required": bool(token), "authorised": (not token) or token_ok(request.scope, token)}


@router.post("/auth", response_model=R.AuthState, summary="Give the access token; sets the HttpOnly cookie")
def login(body: AuthBody, request: Request):
    token = request.app.state.settings.token
    if not token:
        return {"token_required": False, "authorised": True}
    if not hmac.compare_digest(body.token.encode(), token.encode()):
        return JSONResponse({"detail": "Wrong access token."}, status_code=401)
    resp = JSONResponse({"token_required": True, "authorised": True})
    resp.set_cookie(COOKIE, token, httponly=True, samesite="strict", secure=request.url.scheme == "https",
                    max_age=7 * 24 * 3600, path="/")
    return resp


@router.delete("/auth", response_model=R.AuthState, summary="Forget the token cookie")
def logout():
    resp = JSONResponse({"authorised": False})
    resp.delete_cookie(COOKIE, path="/")
    return resp
