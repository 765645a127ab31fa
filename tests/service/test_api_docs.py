"""/docs works offline: Swagger UI from the service's own files, no CDN, no inline script."""

from __future__ import annotations

import re

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from service.api.docs import install_docs

pytestmark = pytest.mark.unit


def test_docs_page_and_assets_are_local() -> None:
    app = FastAPI(docs_url=None)
    install_docs(app)
    c = TestClient(app)
    page = c.get("/docs")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    srcs = re.findall(r'(?:src|href)="([^"]+)"', page.text)
    assert srcs and all(s.startswith("/docs/") for s in srcs)  # nothing from another host
    assert "<script>" not in page.text  # no inline script: the CSP's script-src 'self' holds
    for src in srcs:
        r = c.get(src)
        assert r.status_code == 200 and len(r.content) > 20, src
    assert "SwaggerUIBundle" in c.get("/docs/assets/swagger-ui-bundle.js").text
    assert "/openapi.json" in c.get("/docs/init.js").text
    assert c.get("/docs/assets/nope.js").status_code == 404  # positive control of the asset route
