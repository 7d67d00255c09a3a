"""REST transport (FastAPI): ``POST /v1/plan``, ``/healthz``, ``/readyz``, ``/metrics``, ``/docs``.

Thin: decode (``service.serving.rest.schema`` / ``service.core.cloud_io``) -> ``Planner.plan``
-> encode. ``POST /v1/plan`` takes, by ``Content-Type``:

- ``application/json``: a ``PlanRequest`` (mirrors ``graspd.v1.PlanRequest``);
  ``cloud.points`` as base64 little-endian float32 or a small nested list.
- ``application/octet-stream`` (or ``application/x-npy``): ``.npy`` bytes of an (N, 3) array.
- ``application/x-ply`` / ``application/x-pcd``: a PLY (ascii, binary) or PCD (ascii, binary) file.
- ``multipart/form-data``: the same files in a form field named ``file``.

For the binary forms (everything but JSON) the options travel in query
parameters: ``options`` = the ``PlanOptions`` JSON object (URL-encoded, same
schema as ``options`` in the JSON body), ``frame`` = the cloud frame,
``camera_pose`` = a ``Pose`` JSON object. With any body, ``format=graspnet`` answers
with the grasps as graspnetAPI's (N, 17) ``GraspGroup`` array in a ``.npy`` body
(``service.serving.formats``) instead of the JSON ``PlanResponse``. Errors: ``{"code", "field",
"message", "detail"}`` with the status from ``service.serving.status.status_for``;
413 for a body over ``max_body_bytes``, 429 (with ``Retry-After``) when
``max_in_flight`` plans already run, 504 when the plan is not done within
``request_timeout_s``, 401 without a valid API key (when keys are configured;
``/healthz``, ``/readyz``, ``/docs`` and ``/openapi.json`` stay open).

Every response carries ``x-request-id`` (the client's, when it sent a sane one;
else a new one), and every log line a request causes carries it too.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import anyio.to_thread
from fastapi import FastAPI, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, Response

from service import __version__
from service.core.cloud_io import decode_file
from service.core.depth_io import PNG_MAGIC
from service.core.errors import (
    DeadlineExceeded,
    GraspdError,
    InvalidArgument,
    Overloaded,
    ResourceExhausted,
    ShuttingDown,
    Unauthenticated,
)
from service.serving.auth import check_api_key
from service.serving.dataplane import Planner
from service.serving.formats import (
    GRASPNET_FORMAT,
    NPY_MEDIA_TYPE,
    RESPONSE_FORMATS,
    graspnet_from_response,
    npy_bytes,
    response_format,
)
from service.serving.logs import REQUEST_ID_HEADER, request_id_from, request_id_var
from service.serving.rest.schema import (
    ErrorBody,
    PlanRequest,
    PlanResponse,
    depth_upload_to_domain,
    options_to_domain,
    parse_intrinsics_json,
    parse_options_json,
    parse_pose_json,
    parse_request_json,
    parse_target_json,
    plan_to_rest,
    pose_to_domain,
    request_to_domain,
    target_to_domain,
)
from service.serving.rest.viewer import create_viewer_router
from service.serving.settings import Settings
from service.serving.status import status_for, status_name
from service.serving.wire import CloudInput

log = logging.getLogger("graspd.rest")
access = logging.getLogger("graspd.access")
QUIET_PATHS = frozenset({"/healthz", "/readyz", "/metrics"})
TRANSPORT = "rest"
# How often a REST request waiting for its plan looks whether the server began to stop.
STOP_POLL_S = 0.25
PNG_MEDIA_TYPE = "image/png"  # a 16-bit depth image, with the intrinsics query parameter
FILE_TYPES = (
    "application/octet-stream",
    "application/x-npy",
    "application/x-ply",
    "application/ply",
    "application/x-pcd",
    "application/pcd",
)


def error_response(exc: GraspdError, retry_after_s: int = 1) -> JSONResponse:
    mapping = status_for(exc)
    body = {"code": mapping.grpc_code.name, "field": exc.field, "message": exc.message, "detail": exc.detail}
    headers = {}
    if isinstance(exc, Overloaded):
        headers["retry-after"] = str(retry_after_s)
    elif isinstance(exc, Unauthenticated):
        headers["www-authenticate"] = 'Bearer realm="graspd"'
    return JSONResponse(body, status_code=mapping.http_status, headers=headers)


class RequestIdMiddleware:
    """Pure ASGI: a request id per HTTP request (client's ``x-request-id`` or new), echoed in the
    response headers, set in ``request_id_var`` for the logs; one access log line per request."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        sent = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", ())}
        request_id = request_id_from(sent.get(REQUEST_ID_HEADER))
        token = request_id_var.set(request_id)
        start = time.perf_counter()
        status = {"code": 500}

        async def send_with_id(message: dict) -> None:
            if message["type"] == "http.response.start":
                status["code"] = message["status"]
                message["headers"] = [*message.get("headers", []), (REQUEST_ID_HEADER.encode(), request_id.encode())]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            path = scope.get("path")
            # Probes and scrapes every few seconds would drown the plans: debug level, unless they fail.
            level = logging.DEBUG if path in QUIET_PATHS and status["code"] < 400 else logging.INFO
            access.log(
                level,
                "%s %s %d",
                scope.get("method"),
                path,
                status["code"],
                extra={
                    "transport": TRANSPORT,
                    "method": scope.get("method"),
                    "path": scope.get("path"),
                    "status": status["code"],
                    "duration_ms": round((time.perf_counter() - start) * 1e3, 2),
                    "client": (scope.get("client") or ("", 0))[0],
                },
            )
            request_id_var.reset(token)


def _internal_response() -> JSONResponse:
    message = "internal error (logged on the server)"
    return JSONResponse({"code": "INTERNAL", "field": "", "message": message, "detail": message}, status_code=500)


async def read_body(request: Request, max_bytes: int) -> bytes:
    """The request body, refusing (413) anything over ``max_bytes`` before reading it all."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > max_bytes:
        raise ResourceExhausted("body", f"{int(declared)} bytes is more than the limit of {max_bytes} bytes")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > max_bytes:
            raise ResourceExhausted("body", f"more than the limit of {max_bytes} bytes")
        chunks.append(chunk)
    return b"".join(chunks)


async def _multipart_file(request: Request, body: bytes) -> tuple[bytes, str | None, str | None]:
    async def replay() -> dict[str, Any]:
        return {"type": "http.request", "body": body, "more_body": False}

    try:
        form = await Request(request.scope, replay).form()
    except Exception as exc:  # starlette: MultiPartException / HTTPException(400)
        raise InvalidArgument(
            "body",
            f"malformed multipart/form-data: {getattr(exc, 'detail', None) or getattr(exc, 'message', None) or exc}",
        ) from None
    try:
        upload = form.get("file")
        if upload is None or isinstance(upload, str):
            raise InvalidArgument(
                "file", "multipart/form-data needs a file field named 'file' (a .npy, PLY or PCD file)"
            )
        return await upload.read(), upload.content_type, upload.filename
    finally:
        await form.close()


_REQUEST_BODY_DOC = {
    "required": True,
    "content": {
        "application/json": {"schema": {"$ref": "#/components/schemas/PlanRequest"}},
        "application/octet-stream": {
            "schema": {"type": "string", "format": "binary", "description": ".npy of an (N, 3) float array (m)"}
        },
        "application/x-ply": {
            "schema": {"type": "string", "format": "binary", "description": "PLY, ascii or binary_little_endian"}
        },
        "application/x-pcd": {
            "schema": {"type": "string", "format": "binary", "description": "PCD, DATA ascii or binary"}
        },
        "image/png": {
            "schema": {
                "type": "string",
                "format": "binary",
                "description": "a 16-bit grey depth PNG (units of depth_scale m), with the intrinsics query parameter",
            }
        },
        "multipart/form-data": {
            "schema": {
                "type": "object",
                "required": ["file"],
                "properties": {"file": {"type": "string", "format": "binary"}},
            }
        },
    },
}


async def _plan_or_give_up(work: asyncio.Future[Any], deadline: float, planner: Planner, settings: Settings) -> Any:
    """The plan's result, or an error once the request timeout passes (504) or the server's
    shutdown grace is about to end (503: ``Planner.stop_by``, which can be set while this
    waits, so it is looked at every ``STOP_POLL_S``). Either way the plan's thread cannot
    be stopped: it finishes (keeping its in-flight slot) and its answer is dropped."""
    while True:
        stop_by = planner.stop_by
        until = deadline if stop_by is None else min(deadline, stop_by)
        done, _ = await asyncio.wait({work}, timeout=max(min(until - time.monotonic(), STOP_POLL_S), 0.0))
        if done:
            return work.result()
        now = time.monotonic()
        if stop_by is not None and now >= stop_by:
            work.cancel()
            raise ShuttingDown(
                "", "the server is shutting down and the plan was not done within its shutdown grace; retry elsewhere"
            )
        if now >= deadline:
            work.cancel()
            raise DeadlineExceeded(
                "", f"the plan was not done within the request timeout of {settings.request_timeout_s:g} s"
            )


def create_app(settings: Settings, planner: Planner) -> FastAPI:
    """The REST app around ``planner`` (``Planner.from_settings``; shared with gRPC, and so are its metrics).

    Its lifespan starts the planner's warm-up (idempotent).
    """
    metrics = planner.metrics

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        planner.start_warm_up()
        yield

    app = FastAPI(
        title="graspd",
        version=__version__,
        description=(
            "Stateless grasp inference: a table-top point cloud in, objects and ranked 6-DoF parallel-jaw grasps out. "
            "Units: metres. Quaternions: (x, y, z, w). Grasp frame: x = approach, y = closing, z = x × y, origin "
            "between the fingertips, expressed in the cloud frame. The wire contract is proto/graspd/v1/graspd.proto; "
            "this API mirrors its field names."
        ),
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.planner = planner
    app.state.metrics = metrics
    app.add_middleware(RequestIdMiddleware)

    @app.exception_handler(GraspdError)
    async def _domain_error(_request: Request, exc: GraspdError) -> JSONResponse:
        return error_response(exc, settings.retry_after_s)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        first = exc.errors()[0] if exc.errors() else {}
        loc = [str(p) for p in first.get("loc", ()) if p not in ("body", "query")]
        return error_response(InvalidArgument(".".join(loc) or "request", str(first.get("msg", "invalid"))))

    @app.exception_handler(Exception)
    async def _internal_error(_request: Request, exc: Exception) -> JSONResponse:
        log.error("unhandled error", exc_info=exc)
        return _internal_response()

    @app.get("/healthz", tags=["health"], summary="Liveness: the process answers")
    async def healthz() -> dict[str, str]:
        return {"status": "ok"}

    @app.get(
        "/readyz",
        tags=["health"],
        summary="Readiness: warmed up and serving plans",
        responses={503: {"description": "warming up"}},
    )
    async def readyz() -> JSONResponse:
        if planner.ready:
            return JSONResponse({"status": "ready"})
        if planner.draining:
            return JSONResponse({"status": "draining"}, status_code=503)
        return JSONResponse({"status": "warming up", "error": planner.warm_up_error}, status_code=503)

    @app.get(
        "/metrics",
        tags=["health"],
        summary="Prometheus metrics (text exposition format)",
        responses={401: {"model": ErrorBody}},
    )
    async def metrics_endpoint(request: Request) -> Response:
        check_api_key(request.headers, settings.api_keys)
        return Response(metrics.render(), media_type=metrics.content_type)

    @app.post(
        "/v1/plan",
        tags=["plan"],
        summary="Plan grasps for one point cloud",
        response_model=PlanResponse,
        responses={
            200: {
                "content": {
                    NPY_MEDIA_TYPE: {
                        "schema": {
                            "type": "string",
                            "format": "binary",
                            "description": "format=graspnet: .npy of the (N, 17) float64 GraspGroup array",
                        }
                    }
                }
            },
            400: {"model": ErrorBody},
            401: {"model": ErrorBody},
            413: {"model": ErrorBody},
            429: {"model": ErrorBody},
            503: {"model": ErrorBody},
            504: {"model": ErrorBody},
        },
        openapi_extra={"requestBody": _REQUEST_BODY_DOC},
    )
    async def plan_endpoint(
        request: Request,
        options: str | None = Query(
            None, description="binary bodies only: PlanOptions as JSON (same schema as `options` in the JSON body)"
        ),
        frame: str | None = Query(None, description='binary bodies only: the cloud frame; unset = "base"'),
        camera_pose: str | None = Query(None, description="binary bodies only: T_frame_camera as a Pose JSON object"),
        intrinsics: str | None = Query(
            None,
            description='binary bodies only: {"fx", "fy", "cx", "cy"} (pixels, OpenCV convention) as JSON; given, '
            "the body is a depth image: a 16-bit grey PNG (units of depth_scale) or an (H, W) uint16 / float32 .npy",
        ),
        depth_scale: float | None = Query(
            None, description="with intrinsics, for uint16 depth: metres per unit, in (0, 1]; unset = 0.001"
        ),
        target: str | None = Query(None, description="binary bodies only: the Target as JSON (what to grasp)"),
        format_: str | None = Query(
            None,
            alias="format",
            description=f"the response: {' or '.join(RESPONSE_FORMATS)} (graspnetAPI's GraspGroup array as .npy); "
            "unset = json",
        ),
    ) -> Response:
        start = time.perf_counter()
        deadline = time.monotonic() + settings.request_timeout_s
        try:
            check_api_key(request.headers, settings.api_keys)
            wanted = response_format(format_)
            body = await read_body(request, settings.limits.max_body_bytes)
            content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
            if content_type == "application/json":
                if options or frame or camera_pose or intrinsics or depth_scale is not None or target:
                    raise InvalidArgument(
                        "options",
                        "with a JSON body put options, frame, camera_pose, the depth image and the target in the "
                        "body, not the query",
                    )
                parsed = parse_request_json(body)
                points, rgb, plan_options = request_to_domain(parsed, max_list_points=settings.max_list_points)
            else:
                # the options first: a request with a bad option and a bad body hears of the option
                pose = pose_to_domain(parse_pose_json(camera_pose), "camera_pose")
                given_options = parse_options_json(options)
                plan_options = options_to_domain(given_options, frame=frame, camera_pose=pose)
                given_target = parse_target_json(target)
                if content_type == "multipart/form-data":
                    data, file_type, filename = await _multipart_file(request, body)
                    field = "file"
                elif content_type in (*FILE_TYPES, PNG_MEDIA_TYPE):
                    data, file_type, filename, field = body, content_type, None, "body"
                else:
                    raise InvalidArgument(
                        "content-type",
                        f"{content_type or '(none)'} is not supported; "
                        f"use application/json, {', '.join(FILE_TYPES)}, {PNG_MEDIA_TYPE} (a depth image, with "
                        "intrinsics) or multipart/form-data",
                    )
                if intrinsics:
                    cloud = depth_upload_to_domain(
                        data, parse_intrinsics_json(intrinsics), depth_scale, frame, pose, field
                    )
                else:
                    if file_type == PNG_MEDIA_TYPE or data.startswith(PNG_MAGIC):
                        raise InvalidArgument("intrinsics", "a PNG body is a depth image: give its intrinsics")
                    if depth_scale is not None:
                        raise InvalidArgument("depth_scale", "only for a depth image (with intrinsics)")
                    decoded = decode_file(data, content_type=file_type, filename=filename, field=field)
                    cloud = CloudInput(decoded.points, decoded.rgb, frame, pose)
                if intrinsics or given_target is not None:  # the frame, pose and target come from the cloud
                    plan_options = options_to_domain(
                        given_options,
                        frame=cloud.frame,
                        camera_pose=cloud.camera_pose,
                        target=target_to_domain(given_target, cloud),
                    )
                points, rgb = cloud.points, cloud.rgb
            work = asyncio.ensure_future(
                anyio.to_thread.run_sync(
                    lambda: planner.plan(points, plan_options, deadline=deadline, rgb=rgb), abandon_on_cancel=True
                )
            )
            result = await _plan_or_give_up(work, deadline, planner, settings)
            content = plan_to_rest(result)
            if wanted == GRASPNET_FORMAT:
                array = graspnet_from_response(content, height=plan_options.gripper.finger_breadth)
                reply: Response = Response(npy_bytes(array), media_type=NPY_MEDIA_TYPE)
            else:
                reply = JSONResponse(content)
        except GraspdError as exc:
            metrics.observe_request(TRANSPORT, status_name(exc), time.perf_counter() - start, type(exc).__name__)
            if isinstance(exc, Overloaded):
                log.warning("overloaded: plan refused", extra={"in_flight": planner.in_flight})
            return error_response(exc, settings.retry_after_s)
        except Exception:
            log.exception("plan failed")
            metrics.observe_request(TRANSPORT, "INTERNAL", time.perf_counter() - start, "Internal")
            return _internal_response()
        metrics.observe_request(TRANSPORT, "OK", time.perf_counter() - start)
        return reply

    app.include_router(create_viewer_router())

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
        request_schema = PlanRequest.model_json_schema(ref_template="#/components/schemas/{model}")
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        components.update(request_schema.pop("$defs", {}))
        components["PlanRequest"] = request_schema
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


__all__ = ["create_app"]
