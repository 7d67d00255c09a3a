"""The browser viewer (``GET /viewer``) in headless Chromium against the real server on loopback.

Chromium is driven over its DevTools protocol on a pipe (``--remote-debugging-pipe``: no port,
no websocket): the test opens the page, puts the standard scene's ``.npy`` into the page's file
input as a user's upload would, waits (bounded) for the page's state to say the plan was drawn,
and screenshots it. The picture must hold the grasps' colours (the outlines) and the cloud's
violet..cyan height colours inside the 3-D view. A bad file must show the server's error body
as text. Chromium resolves no host but loopback and runs no background services.

Chromium (Debian's package) and the vendored three.js come with ``scripts/bootstrap.sh dev``, so
their absence is a failure, not a skip.
"""

from __future__ import annotations

import base64
import colorsys
import fcntl
import io
import json
import os
import select
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from loopback import TEST_MAX_POINTS, Server, table_scene
from PIL import Image

from service.core.cloud_io import write_pcd, write_ply
from service.core.gripper import DEFAULT_GRIPPER, PRESETS
from service.scenes import synthetic
from service.serving.rest.viewer import (
    MISSING_VENDOR_MESSAGE,
    VIEWER_DIR,
    create_viewer_router,
    missing_vendored_files,
)

# The standard scene seen by a quarter-resolution D415 (160x120): under the test server's point limit.
VIEW = synthetic.Intrinsics(width=160, height=120, fx=154.0, fy=154.0, cx=80.0, cy=60.0)
WINDOW = (1280, 800)
SCREENSHOT_COPY = Path("/tmp/viewer_screenshot.png")
START_TIMEOUT_S = 20.0
PAGE_TIMEOUT_S = 20.0
PLAN_TIMEOUT_S = 90.0
COMMAND_TIMEOUT_S = 30.0
POLL_S = 0.2
# A pixel has a grasp's colour when every channel is within this of one of the drawn colours, and it
# is no grey; enough of them that a few stray pixels cannot pass for drawn outlines.
COLOUR_TOLERANCE = 16
MIN_CHROMA = 60
MIN_GRASP_PIXELS = 300
# The cloud's colours (violet..cyan): blue well above red, and at least green.
MIN_CLOUD_PIXELS = 3000
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",  # the tests run as root
    "--remote-debugging-pipe",
    # WebGL without a GPU: ANGLE on SwiftShader, Chromium's software renderer.
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--ignore-gpu-blocklist",
    f"--window-size={WINDOW[0]},{WINDOW[1]}",
    "--hide-scrollbars",
    "--mute-audio",
    # Nothing may leave the machine: every host but loopback fails to resolve, and the
    # background services (updates, sync, metrics, safe browsing, translation) are off.
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
    "--no-proxy-server",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-default-apps",
    "--disable-extensions",
    "--disable-breakpad",
    "--disable-domain-reliability",
    "--disable-client-side-phishing-detection",
    "--safebrowsing-disable-auto-update",
    "--metrics-recording-only",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-features=Translate,OptimizationHints,MediaRouter,AutofillServerCommunication",
]


class DevTools:
    """Chromium's DevTools protocol over ``--remote-debugging-pipe`` (fd 3 in, fd 4 out, NUL-framed JSON)."""

    def __init__(self, chromium: str, profile: Path) -> None:
        to_browser, self._to_browser = os.pipe()
        self._from_browser, from_browser = os.pipe()
        # Above any fd the redirections below write to, whatever numbers os.pipe gave.
        high = [fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (to_browser, from_browser)]
        for fd in (to_browser, from_browser):
            os.close(fd)
        self.stderr = profile / "chromium.log"
        with self.stderr.open("wb") as log:
            self.process = subprocess.Popen(
                ["bash", "-c", f'exec 3<&{high[0]} 4>&{high[1]} {high[0]}<&- {high[1]}>&-; exec "$@"', "chromium"]
                + [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile / 'profile'}", "about:blank"],
                pass_fds=tuple(high),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=log,
            )
        for fd in high:
            os.close(fd)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict[str, Any]] = []
        self.session = ""

    def send(self, method: str, params: dict[str, Any] | None = None, timeout_s: float = COMMAND_TIMEOUT_S) -> Any:
        self._next_id += 1
        message: dict[str, Any] = {"id": self._next_id, "method": method, "params": params or {}}
        if self.session:
            message["sessionId"] = self.session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self._read(deadline, method)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise AssertionError(f"DevTools {method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def _read(self, deadline: float, waiting_for: str) -> dict[str, Any]:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            ready, _, _ = select.select([self._from_browser], [], [], max(left, 0.0))
            if not ready:
                raise AssertionError(f"no DevTools answer to {waiting_for} within the timeout; {self.log_tail()}")
            chunk = os.read(self._from_browser, 1 << 20)
            if not chunk:
                raise AssertionError(f"Chromium closed its DevTools pipe; {self.log_tail()}")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def evaluate(self, expression: str) -> Any:
        result = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True})
        if "exceptionDetails" in result:
            raise AssertionError(f"page script {expression!r} threw: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, until: tuple[Any, ...], timeout_s: float) -> Any:
        """Poll ``expression`` until its value is one of ``until``; fail after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        value = None
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value in until:
                return value
            time.sleep(POLL_S)
        raise AssertionError(f"{expression} was {value!r}, not one of {until}, after {timeout_s} s; {self.page_log()}")

    def page_log(self) -> str:
        """The page's console messages and uncaught exceptions so far, for a failure message."""
        lines = []
        for event in self.events:
            if event.get("method") == "Runtime.consoleAPICalled":
                args = event["params"].get("args", [])
                lines.append("console: " + " ".join(str(a.get("value", a.get("description", ""))) for a in args))
            elif event.get("method") == "Runtime.exceptionThrown":
                details = event["params"]["exceptionDetails"]
                lines.append("exception: " + str(details.get("exception", {}).get("description", details.get("text"))))
        return "page log: " + ("; ".join(lines) if lines else "(empty)")

    def log_tail(self) -> str:
        text = self.stderr.read_text(errors="replace") if self.stderr.exists() else ""
        return "chromium log: " + (text[-2000:] or "(empty)")

    def close(self) -> None:
        try:
            if self.process.poll() is None:
                self.session = ""
                self.send("Browser.close", timeout_s=5.0)
        except (AssertionError, OSError):
            pass
        finally:
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
            os.close(self._to_browser)
            os.close(self._from_browser)


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DevTools]:
    """Headless Chromium with one page attached (``DevTools.session``), 1280x800 CSS pixels."""
    chromium = shutil.which("chromium")
    assert chromium, "chromium missing: scripts/bootstrap.sh installs Debian's chromium with the dev extra"
    assert not missing_vendored_files(), "three.js is not vendored: run scripts/vendor_three.sh"
    devtools = DevTools(chromium, tmp_path_factory.mktemp("chromium"))
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        pages: list[dict[str, Any]] = []
        while not pages and time.monotonic() < deadline:
            targets = devtools.send("Target.getTargets", timeout_s=START_TIMEOUT_S)["targetInfos"]
            pages = [t for t in targets if t["type"] == "page"]
            if not pages:
                time.sleep(POLL_S)
        assert pages, f"Chromium opened no page within {START_TIMEOUT_S} s; {devtools.log_tail()}"
        attached = devtools.send("Target.attachToTarget", {"targetId": pages[0]["targetId"], "flatten": True})
        devtools.session = attached["sessionId"]
        devtools.send("Runtime.enable")
        devtools.send("Page.enable")
        devtools.send(
            "Emulation.setDeviceMetricsOverride",
            {"width": WINDOW[0], "height": WINDOW[1], "deviceScaleFactor": 1, "mobile": False},
        )
        yield devtools
    finally:
        devtools.close()


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The standard scene as .npy (base frame, metres), as a robot would save it."""
    rendered = synthetic.render_point_cloud(synthetic.standard_scene(0), intrinsics=VIEW)
    assert len(rendered.points_world) < TEST_MAX_POINTS
    path = tmp_path_factory.mktemp("scene") / "standard_0.npy"
    np.save(path, rendered.points_world.astype("<f4"))
    return path


def open_viewer(browser: DevTools, server: Server) -> None:
    browser.send("Page.navigate", {"url": f"{server.http_url}/viewer"})
    state = "(document.body && document.body.dataset.state) || ''"
    browser.wait_for(state, ("idle", "error"), PAGE_TIMEOUT_S)
    assert browser.evaluate("window.graspdViewer.state") == "idle", browser.evaluate("window.graspdViewer.error")


def upload(browser: DevTools, path: Path) -> str:
    """Put ``path`` into the page's file input (as a user's choice would) and wait for the outcome."""
    root = browser.send("DOM.getDocument")["root"]["nodeId"]
    node = browser.send("DOM.querySelector", {"nodeId": root, "selector": "#file"})["nodeId"]
    browser.send("DOM.setFileInputFiles", {"nodeId": node, "files": [str(path)]})
    return browser.wait_for("window.graspdViewer.state", ("drawn", "error"), PLAN_TIMEOUT_S)


def screenshot(browser: DevTools) -> np.ndarray:
    png = base64.b64decode(browser.send("Page.captureScreenshot", {"format": "png"})["data"])
    SCREENSHOT_COPY.write_bytes(png)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def score_colours(scores: list[float]) -> np.ndarray:
    """The page's score ramp (viewer.js scoreColour), (N, 3) in 0..255: hue 0..120 degrees over the shown
    scores' range (widened by 0.01 when they are all equal, as ``graspd plan --show``), full saturation,
    lightness 0.5."""
    low, high = min(scores), max(scores)
    if high - low < 1e-6:
        low, high = low - 0.01, high + 0.01
    hues = np.clip((np.asarray(scores) - low) / (high - low), 0.0, 1.0) * 120.0 / 360.0
    rgb = [colorsys.hls_to_rgb(float(hue), 0.5, 1.0) for hue in hues]
    return np.round(np.array(rgb) * 255).astype(np.int16)


def test_viewer_draws_the_cloud_and_the_grasps_of_an_uploaded_file(
    browser: DevTools, server: Server, scene_file: Path
) -> None:
    open_viewer(browser, server)
    state = upload(browser, scene_file)
    assert state == "drawn", browser.evaluate("window.graspdViewer.error")
    drawn = browser.evaluate(
        "JSON.stringify({plan: graspdViewer.plan, colours: graspdViewer.graspColours, points: graspdViewer.pointCount,"
        " box: document.querySelector('#view canvas').getBoundingClientRect().toJSON(),"
        " top: Number(document.getElementById('top').value)})"
    )
    page = json.loads(drawn)
    # What the page drew is what any client gets for the same bytes.
    with httpx.Client(timeout=60.0) as client:
        direct = client.post(
            f"{server.http_url}/v1/plan", content=scene_file.read_bytes(), headers={"content-type": "application/x-npy"}
        ).json()
    assert [g["score"] for g in page["plan"]["grasps"]] == [g["score"] for g in direct["grasps"]]
    grasps = page["plan"]["grasps"][: page["top"]]
    assert grasps, "the plan of the standard scene has no grasps"
    assert page["points"] == len(np.load(scene_file))
    colours = score_colours([g["score"] for g in grasps])
    # The page's colours through three's sRGB <-> linear round trip: within a step of the ramp.
    drawn_colours = np.array([[int(h[i : i + 2], 16) for i in (1, 3, 5)] for h in page["colours"]])
    assert drawn_colours.shape == colours.shape and np.abs(drawn_colours - colours).max() <= 2

    image = screenshot(browser)
    assert image.shape[:2] == (WINDOW[1], WINDOW[0])
    box = page["box"]
    left, top = int(box["left"]) + 1, int(box["top"]) + 1
    right, bottom = int(box["right"]) - 1, int(box["bottom"]) - 1
    assert right - left > 400 and bottom - top > 400, f"the 3-D view is only {box}"
    view = image[top:bottom, left:right].reshape(-1, 3)
    chroma = view.max(axis=1) - view.min(axis=1)
    near = (np.abs(view[:, None, :] - colours[None, :, :]).max(axis=2) <= COLOUR_TOLERANCE).any(axis=1)
    grasp_pixels = int(np.count_nonzero(near & (chroma >= MIN_CHROMA)))
    red, green, blue = view[:, 0], view[:, 1], view[:, 2]
    cloud_pixels = int(np.count_nonzero((blue >= red + 40) & (blue >= green) & (blue >= 90)))
    assert grasp_pixels >= MIN_GRASP_PIXELS, f"{grasp_pixels} pixels of the grasps' colours in the view"
    assert cloud_pixels >= MIN_CLOUD_PIXELS, f"{cloud_pixels} pixels of the cloud's colours in the view"
    text = browser.evaluate("document.getElementById('summary').textContent")
    assert f"grasps{len(direct['grasps'])}" in text


@pytest.mark.parametrize("suffix, binary", [("ply", True), ("ply", False), ("pcd", True), ("pcd", False)])
def test_viewer_reads_ply_and_pcd_files(
    browser: DevTools, server: Server, tmp_path: Path, suffix: str, binary: bool
) -> None:
    points = table_scene()
    path = tmp_path / f"table.{suffix}"
    path.write_bytes(write_ply(points, binary=binary) if suffix == "ply" else write_pcd(points, binary=binary))
    open_viewer(browser, server)
    assert upload(browser, path) == "drawn", browser.evaluate("window.graspdViewer.error")
    assert browser.evaluate("graspdViewer.pointCount") == len(points)
    assert browser.evaluate("graspdViewer.plan.grasps.length") > 0


def test_viewer_shows_the_servers_error_body(browser: DevTools, server: Server, tmp_path: Path) -> None:
    bad = tmp_path / "flat.npy"
    np.save(bad, np.zeros((10, 2), dtype="<f4"))
    open_viewer(browser, server)
    assert upload(browser, bad) == "error"
    shown = browser.evaluate("document.getElementById('error').textContent")
    assert shown == browser.evaluate("graspdViewer.error")
    assert shown.startswith("HTTP 400 INVALID_ARGUMENT (field body): ")
    assert "(N, 3)" in shown


def test_viewer_routes_on_the_real_server(server: Server) -> None:
    with httpx.Client(base_url=server.http_url, timeout=10.0) as client:
        page = client.get("/viewer")
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert "script-src 'self'" in page.headers["content-security-policy"]
        assert client.get("/viewer/static/viewer.js").headers["content-type"].startswith("text/javascript")
        licence = client.get("/viewer/static/vendor/LICENSE")
        assert licence.status_code == 200 and "MIT License" in licence.text
        presets = client.get("/viewer/gripper.json").json()
        assert presets["default"] == DEFAULT_GRIPPER
        assert presets["presets"][DEFAULT_GRIPPER]["finger_length"] == PRESETS[DEFAULT_GRIPPER].finger_length
        # The page itself only at /viewer; nothing outside the folder, even a file that exists there.
        for outside in ("index.html", "..%2Frest%2Fviewer.py", "%2e%2e/rest/app.py", "vendor/missing.js"):
            missing = client.get(f"/viewer/static/{outside}")
            assert missing.status_code == 404 and missing.json()["code"] == "NOT_FOUND", outside
        # The viewer has no API of its own: the OpenAPI schema (and so the fuzz test) does not see it.
        assert not [p for p in client.get("/openapi.json").json()["paths"] if p.startswith("/viewer")]


def test_viewer_without_vendored_three_answers_503_and_leaves_the_rest(tmp_path: Path) -> None:
    shutil.copy(VIEWER_DIR / "index.html", tmp_path / "index.html")
    app = FastAPI()
    app.include_router(create_viewer_router(tmp_path))

    @app.get("/healthz")
    async def healthz() -> dict[str, str]:
        return {"status": "ok"}

    with TestClient(app) as client:
        page = client.get("/viewer")
        assert page.status_code == 503
        assert page.text == MISSING_VENDOR_MESSAGE + "\n" and "scripts/vendor_three.sh" in page.text
        assert client.get("/healthz").json() == {"status": "ok"}
