"""The browser viewer, served beside the REST API (``include_in_schema=False``: no API of its own).

- ``GET /viewer``: the page (``service/serving/viewer/index.html``). It takes a ``.npy`` / PLY / PCD
  file, sends it as it is to this server's ``POST /v1/plan`` (same origin, the binary-body form),
  and draws the cloud and the returned grasps with three.js. 503 with a one-line hint when three.js
  is not vendored (``scripts/vendor_three.sh``); the rest of the server does not depend on it.
- ``GET /viewer/static/PATH``: the page's script and style and the vendored three.js files with
  three's licence (``.js``, ``.css`` and extension-less text files only, nothing outside the folder).
- ``GET /viewer/gripper.json``: the gripper presets (``service.core.gripper.PRESETS``, metres) and
  the default one, which the page draws the grasp outlines with.

The page's Content-Security-Policy allows scripts, styles and requests to this origin only.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from fastapi import APIRouter
from fastapi.responses import FileResponse, JSONResponse, PlainTextResponse, Response

from service.core.gripper import DEFAULT_GRIPPER, PRESETS

VIEWER_DIR = Path(__file__).resolve().parent.parent / "viewer"
VENDOR_DIR = "vendor"
# What scripts/vendor_three.sh puts in VENDOR_DIR and the page imports (LICENSE: three's MIT licence).
VENDORED_FILES = ("three.module.js", "three.core.js", "OrbitControls.js", "LICENSE")
MISSING_VENDOR_MESSAGE = "the viewer needs three.js, which is not vendored here: run scripts/vendor_three.sh"
# By suffix: the only files /viewer/static serves (LICENSE and VERSION have none).
STATIC_MEDIA_TYPES = {
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    "": "text/plain; charset=utf-8",
}
HTML_MEDIA_TYPE = "text/html; charset=utf-8"
# 'self' only: the page can load code and send plans to this server and nowhere else.
CONTENT_SECURITY_POLICY = (
    "default-src 'none'; script-src 'self'; style-src 'self'; connect-src 'self'; img-src 'self' data:; "
    "base-uri 'none'; form-action 'none'; frame-ancestors 'self'"
)
# The files change with the checkout, not with a release number: revalidate (ETag) on every load.
CACHE_HEADERS = {"cache-control": "no-cache"}


def missing_vendored_files(viewer_dir: Path = VIEWER_DIR) -> list[str]:
    """The vendored three.js files that are not in ``viewer_dir/vendor`` (empty when it is complete)."""
    return [name for name in VENDORED_FILES if not (viewer_dir / VENDOR_DIR / name).is_file()]


def static_file(viewer_dir: Path, path: str) -> Path | None:
    """``viewer_dir/path`` when it is a servable file inside ``viewer_dir``, else None."""
    root = viewer_dir.resolve()
    candidate = (root / path).resolve()
    if not candidate.is_relative_to(root) or not candidate.is_file():
        return None
    return candidate if candidate.suffix in STATIC_MEDIA_TYPES else None


def gripper_presets() -> dict[str, Any]:
    """``{"default": name, "presets": {name: GripperGeometry fields}}``, lengths in metres."""
    return {"default": DEFAULT_GRIPPER, "presets": {name: dataclasses.asdict(g) for name, g in PRESETS.items()}}


def _not_found(path: str) -> JSONResponse:
    message = f"no viewer file {path!r}"
    return JSONResponse(
        {"code": "NOT_FOUND", "field": "path", "message": message, "detail": f"path: {message}"}, status_code=404
    )


def create_viewer_router(viewer_dir: Path = VIEWER_DIR) -> APIRouter:
    """The viewer's routes, reading ``viewer_dir`` on each request (vendoring needs no restart)."""
    router = APIRouter(include_in_schema=False)

    @router.get("/viewer")
    async def viewer_page() -> Response:
        if missing_vendored_files(viewer_dir):
            return PlainTextResponse(MISSING_VENDOR_MESSAGE + "\n", status_code=503)
        headers = {**CACHE_HEADERS, "content-security-policy": CONTENT_SECURITY_POLICY}
        return FileResponse(viewer_dir / "index.html", media_type=HTML_MEDIA_TYPE, headers=headers)

    @router.get("/viewer/gripper.json")
    async def viewer_gripper() -> JSONResponse:
        return JSONResponse(gripper_presets(), headers=CACHE_HEADERS)

    @router.get("/viewer/static/{path:path}")
    async def viewer_static(path: str) -> Response:
        found = static_file(viewer_dir, path)
        if found is None:
            return _not_found(path)
        return FileResponse(found, media_type=STATIC_MEDIA_TYPES[found.suffix], headers=CACHE_HEADERS)

    return router


__all__ = ["create_viewer_router", "missing_vendored_files"]
