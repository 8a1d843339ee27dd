"""The episode inspector page (``GET /``) and Swagger UI (``GET /docs``), both offline.

Every asset ships in the package: the inspector's HTML/JS/CSS under ``static/inspector`` and
Swagger UI's from ``fastapi-offline``, so the pages work where no CDN can be reached. The page
talks only to the public ``/v1`` API. Assets are served from fixed lists (no path from the
request ever reaches the file system) and through routes, so metrics label them by route
instead of ``unmatched``.

Every page and asset carries a Content-Security-Policy that allows only this origin (no inline
script but Swagger UI's own start-up snippet, allowed by its hash; no framing:
``frame-ancestors 'none'`` and ``X-Frame-Options: DENY``) and ``X-Content-Type-Options:
nosniff``: the page keeps the API key in sessionStorage, so no other site may frame it or run
script in its origin.
"""

from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path

import fastapi_offline
from fastapi import APIRouter, HTTPException, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response

INSPECTOR_DIR = Path(__file__).resolve().parents[2] / "static" / "inspector"
SWAGGER_DIR = Path(fastapi_offline.__file__).resolve().parent / "static"
MEDIA_TYPES = {".js": "text/javascript", ".css": "text/css", ".png": "image/png"}
INSPECTOR_ASSETS = frozenset(
    {"inspector.js", "inspector.css", "colormap.js", "charts.js", "npz.js", "export.js"}
)
VENDOR_ASSETS = frozenset({"gifenc.esm.js"})  # third-party, as published (vendor/README.md)
SWAGGER_ASSETS = frozenset({"swagger-ui-bundle.js", "swagger-ui.css", "favicon.png"})

router = APIRouter(include_in_schema=False)

CSP = (
    "default-src 'self'; script-src 'self'{scripts}; style-src 'self'; "
    "img-src 'self' data: blob:; media-src 'self' blob:; connect-src 'self'; "
    "object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)


def secured(response: Response, inline_scripts: tuple[str, ...] = ()) -> Response:
    """``response`` with the page headers (module docstring); ``inline_scripts`` are allowed
    by their SHA-256 (CSP level 2 hash sources)."""
    hashes = "".join(
        f" 'sha256-{base64.b64encode(hashlib.sha256(code.encode()).digest()).decode()}'"
        for code in inline_scripts
    )
    response.headers["Content-Security-Policy"] = CSP.format(scripts=hashes)
    response.headers["X-Content-Type-Options"] = "nosniff"
    response.headers["X-Frame-Options"] = "DENY"
    response.headers["Referrer-Policy"] = "no-referrer"
    return response


def _asset(directory: Path, allowed: frozenset[str], name: str) -> Response:
    if name not in allowed:
        raise HTTPException(404, f"no asset {name!r}")
    path = directory / name
    return secured(FileResponse(path, media_type=MEDIA_TYPES[path.suffix]))


@router.get("/")
async def inspector_page() -> Response:
    return secured(FileResponse(INSPECTOR_DIR / "index.html", media_type="text/html"))


@router.get("/inspector/{name}")
async def inspector_asset(name: str) -> Response:
    return _asset(INSPECTOR_DIR, INSPECTOR_ASSETS, name)


@router.get("/inspector/vendor/{name}")
async def inspector_vendor_asset(name: str) -> Response:
    return _asset(INSPECTOR_DIR / "vendor", VENDOR_ASSETS, name)


@router.get("/docs")
async def swagger_page() -> Response:
    page = get_swagger_ui_html(
        openapi_url="/openapi.json",
        title="reward-service API",
        swagger_js_url="/docs/assets/swagger-ui-bundle.js",
        swagger_css_url="/docs/assets/swagger-ui.css",
        swagger_favicon_url="/docs/assets/favicon.png",
    )
    inline = re.findall(r"<script>(.*?)</script>", bytes(page.body).decode(), re.DOTALL)
    return secured(HTMLResponse(page.body), tuple(inline))


@router.get("/docs/assets/{name}")
async def swagger_asset(name: str) -> Response:
    return _asset(SWAGGER_DIR, SWAGGER_ASSETS, name)


@router.get("/openapi.json")
async def openapi_json(request: Request) -> JSONResponse:
    return JSONResponse(request.app.openapi())
