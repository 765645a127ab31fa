"""``/docs``: Swagger UI served from the service itself (the ``swagger-ui-bundle`` package's files),
so the API documentation works offline and under the dashboard's Content-Security-Policy (no CDN,
no inline script)."""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

PAGE_DIR = Path(__file__).with_name("docs_page")


def install_docs(app: FastAPI) -> None:
    """Serve ``/docs`` (the page), ``/docs/init.js`` and ``/docs/assets/*`` (Swagger UI's files).

    Create the app with ``docs_url=None`` so FastAPI's CDN-based page is not registered too.
    """
    import swagger_ui_bundle

    @app.get("/docs", include_in_schema=False)
    async def docs_page() -> FileResponse:
        return FileResponse(PAGE_DIR / "index.html", media_type="text/html")

    @app.get("/docs/init.js", include_in_schema=False)
    async def docs_init() -> FileResponse:
        return FileResponse(PAGE_DIR / "init.js", media_type="text/javascript")

    app.mount("/docs/assets", StaticFiles(directory=swagger_ui_bundle.swagger_ui_path), name="docs-assets")
