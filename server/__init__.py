"""The NWM Explorer server: a FastAPI app (routers by concern), one model worker, the viser scene
reverse-proxied under ``/viser/`` and the static page under ``/`` (docs/explorer.md, Explorer architecture).

    from server.app import create_app
    from server.settings import Settings
    app = create_app(Settings(untrained=True))
"""
