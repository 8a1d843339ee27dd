"""The page routes in process: the inspector and Swagger UI come from the package, never a CDN.

The browser itself is tests/browser; these check what is served and who may load it.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from reward_service.app import create_app
from tests.contract.conftest import make_settings, serve_in_process
from tests.paths import REPO

STATIC = REPO / "reward_service/static/inspector"


def fetch_all(engine: Any, cache_dir: Path, paths: list[str], **settings: Any) -> list[Any]:
    app = create_app(make_settings(cache_dir, **settings), engine=engine)
    with serve_in_process(app) as client:
        responses = [client.get(path) for path in paths]
        return [*responses, app.openapi()]


def test_pages_are_served_from_the_package(tiny_engine, tmp_path) -> None:
    served = ["/", "/inspector/inspector.js", "/inspector/colormap.js", "/docs",
              "/docs/assets/swagger-ui-bundle.js", "/openapi.json"]  # fmt: skip
    refused = ["/inspector/index.html", "/inspector/..%2Fstatic%2Finspector%2Finspector.js",
               "/docs/assets/redoc.x"]  # fmt: skip
    paths = served + refused
    *responses, spec = fetch_all(tiny_engine, tmp_path, paths)
    page, script, colormap, docs, swagger, openapi, *refused = responses
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert page.text == (STATIC / "index.html").read_text()
    assert script.headers["content-type"].startswith("text/javascript")
    assert script.text == (STATIC / "inspector.js").read_text()
    assert colormap.status_code == 200
    # every script, style and link the pages name is local: nothing needs the internet
    for html in (page.text, docs.text):
        urls = re.findall(r'(?:src|href)="([^"]+)"', html) + re.findall(r"url: '([^']+)'", html)
        urls += re.findall(r'"(https?://[^"]+)"', html)
        assert urls and all(u.startswith(("/", "data:")) for u in urls), urls
    assert "/docs/assets/swagger-ui-bundle.js" in docs.text
    assert swagger.status_code == 200 and len(swagger.content) > 100_000
    assert openapi.json() == spec and "/v1/rewards" in spec["paths"]
    assert "/" not in spec["paths"] and "/docs" not in spec["paths"]  # pages are not the API
    assert [r.status_code for r in refused] == [404, 404, 404]
    assert all(r.json()["error"]["code"] == "not_found" for r in refused)


def test_pages_load_without_a_key_and_the_api_still_needs_one(tiny_engine, tmp_path) -> None:
    """The page must load to ask for the key; everything with data stays behind it."""
    paths = ["/", "/inspector/inspector.js", "/v1/model", "/docs", "/openapi.json"]
    *responses, _ = fetch_all(tiny_engine, tmp_path, paths, auth={"api_keys": ["page-test-key"]})
    assert [r.status_code for r in responses] == [200, 200, 401, 401, 401]


def test_pages_serve_every_module_the_scripts_import(tiny_engine, tmp_path) -> None:
    """Each ``import ... from "/inspector/..."`` of the page's scripts (the vendored encoder
    included) is served from its fixed list: an asset missing there breaks the page offline."""
    imports: set[str] = set()
    for script in STATIC.rglob("*.js"):
        imports |= set(re.findall(r'from\s*"(/inspector/[^"]+)"', script.read_text()))
    assert "/inspector/vendor/gifenc.esm.js" in imports and "/inspector/export.js" in imports
    paths = sorted(imports)
    *responses, _ = fetch_all(tiny_engine, tmp_path, paths)
    for path, response in zip(paths, responses, strict=True):
        assert response.status_code == 200, path
        assert response.headers["content-type"].startswith("text/javascript"), path
        assert response.content == (STATIC / path.removeprefix("/inspector/")).read_bytes()


def test_pages_vendored_code_is_the_published_file() -> None:
    """vendor/README.md names each vendored file's sha256 (as published on npm) and license."""
    import hashlib

    table = (STATIC / "vendor/README.md").read_text()
    vendored = [p for p in (STATIC / "vendor").iterdir() if p.suffix == ".js"]
    assert vendored
    for path in vendored:
        assert f"`{path.name}`" in table
        assert f"`{hashlib.sha256(path.read_bytes()).hexdigest()}`" in table, path.name
        assert (STATIC / "vendor" / path.name.replace(".esm.js", ".LICENSE.md")).exists()
