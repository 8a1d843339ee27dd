"""The episode inspector page (``GET /``) and Swagger UI (``GET /docs``), both offline.

Every asset ships in the package: the inspector's HTML/JS/CSS under ``static/inspector`` and
Swagger UI's from ``fastapi-offline``, so the pages work where no CDN can be reached. The page
talks only to the public ``/v1`` API. Assets are served from fixed lists (no path from the
request ever reaches the file system) and through routes, so metrics label them by route
instead of ``unmatched``.
"""

from __future__ import annotations

from pathlib import Path

import fastapi_offline
from fastapi import APIRouter, HTTPException, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse

INSPECTOR_DIR = Path(__file__).resolve().parents[2] / "static" / "inspector"
SWAGGER_DIR = Path(fastapi_offline.__file__).resolve().parent / "static"
MEDIA_TYPES = {".js": "text/javascript", ".css": "text/css", ".png": "image/png"}
INSPECTOR_ASSETS = frozenset(
    {"inspector.js", "inspector.css", "colormap.js", "charts.js", "npz.js", "export.js"}
)
VENDOR_ASSETS = frozenset({"gifenc.esm.js"})  # third-party, as published (vendor/README.md)
SWAGGER_ASSETS = frozenset({"swagger-ui-bundle.js", "swagger-ui.css", "favicon.png"})

router = APIRouter(include_in_schema=False)


def _asset(directory: Path, allowed: frozenset[str], name: str) -> FileResponse:
    if name not in allowed:
        raise HTTPException(404, f"no asset {name!r}")
    path = directory / name
    return FileResponse(path, media_type=MEDIA_TYPES[path.suffix])


@router.get("/")
async def inspector_page() -> FileResponse:
    return FileResponse(INSPECTOR_DIR / "index.html", media_type="text/html")


@router.get("/inspector/{name}")
async def inspector_asset(name: str) -> FileResponse:
    return _asset(INSPECTOR_DIR, INSPECTOR_ASSETS, name)


@router.get("/inspector/vendor/{name}")
async def inspector_vendor_asset(name: str) -> FileResponse:
    return _asset(INSPECTOR_DIR / "vendor", VENDOR_ASSETS, name)


@router.get("/docs")
async def swagger_page() -> HTMLResponse:
    return get_swagger_ui_html(
        openapi_url="/openapi.json",
        title="reward-service API",
        swagger_js_url="/docs/assets/swagger-ui-bundle.js",
        swagger_css_url="/docs/assets/swagger-ui.css",
        swagger_favicon_url="/docs/assets/favicon.png",
    )


@router.get("/docs/assets/{name}")
async def swagger_asset(name: str) -> FileResponse:
    return _asset(SWAGGER_DIR, SWAGGER_ASSETS, name)


@router.get("/openapi.json")
async def openapi_json(request: Request) -> JSONResponse:
    return JSONResponse(request.app.openapi())
