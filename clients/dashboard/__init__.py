"""The web dashboard: plain static files (``index.html``, ``style.css`` and ES modules, ``app.js`` the entry
point, loaded with ``<script type="module">``), no build step.

The service serves this folder at ``/``; the page talks to the service only through the public API
(``/v1`` REST routes and the live telemetry streams), with the bearer token typed into the page and
kept in the browser's ``localStorage`` (or given once as ``/?token=...``).

Mounting it in a FastAPI/Starlette app, after every API route so that ``/v1`` keeps precedence::

    from clients.dashboard import mount
    mount(app)              # same as app.mount("/", StaticFiles(directory=STATIC_DIR, html=True))
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

#: Folder holding the dashboard's static files.
STATIC_DIR: Path = Path(__file__).resolve().parent

#: Files the page consists of (the service may check they exist).
FILES = ("index.html", "style.css", *sorted(p.name for p in STATIC_DIR.glob("*.js")))  # every ES module


def mount(app: Any, path: str = "/", name: str = "dashboard") -> None:
    """Serve the dashboard from ``app`` at ``path`` (call it after the API routes are added)."""
    from starlette.staticfiles import StaticFiles

    app.mount(path, StaticFiles(directory=STATIC_DIR, html=True), name=name)
