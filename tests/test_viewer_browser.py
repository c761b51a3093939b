"""The viewer in a real browser: headless Chromium (Debian's, installed if missing) renders the
live view and a recorded replay with WebGL on the CPU (SwiftShader). Each test screenshots the
page with the drones and with the drones hidden, and checks the difference is where the
drones project, so a blank page, a missing drone or a misplaced camera all fail."""

from __future__ import annotations

import io
import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from browser import dump_dom, ensure_chromium, screenshot, watching
from test_viewer import run_with, small_run

pytest.importorskip("meshcat")
pytestmark = pytest.mark.browser

SIZE = (900, 600)
FOV_DEG = 75.0  # Meshcat's default camera (vertical field of view)
HIDE_DRONES = 'viewer.set_property(["meshcat", "drones"], "visible", false);'


@pytest.fixture(scope="module")
def chromium() -> Path:
    return ensure_chromium()


@pytest.fixture(scope="module")
def kinematic_run() -> tuple:
    scenario, field, starts = small_run(steps=20)
    return scenario, field, starts


@pytest.fixture(scope="module", params=["kinematic", "mujoco"])
def live_run(request: pytest.FixtureRequest) -> tuple:
    if request.param == "mujoco":
        pytest.importorskip("mujoco")
    return small_run(steps=20, backend=request.param)


def project(points_m: np.ndarray, size_m: tuple[float, float],
            image_px: tuple[int, int] = SIZE) -> np.ndarray:  # fmt: skip
    """Pixel (column, row) of world points in the viewer's initial camera
    (``meshcat_scene.camera_commands``: above and south of the centre, z up)."""
    w, h = size_m
    span = max(w, h)
    centre = np.array([w / 2, h / 2, 0.0])
    eye = centre + np.array([0.0, -0.55 * span, 0.62 * span])
    f = (centre - eye) / np.linalg.norm(centre - eye)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = points_m - eye
    t = np.tan(np.radians(FOV_DEG / 2))
    width, height = image_px
    cols = width / 2 * (1 + (d @ r) / (d @ f) / (t * width / height))
    rows = height / 2 * (1 - (d @ u) / (d @ f) / t)
    return np.stack([cols, rows], axis=1)


def check_drones_drawn(shown: np.ndarray, hidden: np.ndarray, where_m: np.ndarray,
                       size_m: tuple[float, float]) -> None:  # fmt: skip
    """Not blank, and hiding the drones changes pixels at each drone's projection only."""
    assert shown.std() > 20 and len(np.unique(shown.reshape(-1, 3), axis=0)) > 200
    changed = np.abs(shown.astype(int) - hidden.astype(int)).sum(axis=2) > 40
    assert changed.any(), "hiding the drones changed nothing: no drone was drawn"
    height, width = shown.shape[:2]
    px = project(where_m, size_m, (width, height))
    near = np.zeros_like(changed)
    for c, r in px:
        assert 0 <= c < width and 0 <= r < height, f"drone off screen at {(c, r)}"
        r0, c0 = int(r), int(c)
        window = changed[max(r0 - 12, 0) : r0 + 13, max(c0 - 12, 0) : c0 + 13]
        assert window.sum() >= 4, f"no drone drawn near pixel {(c0, r0)}"
        near[max(r0 - 30, 0) : r0 + 31, max(c0 - 30, 0) : c0 + 31] = True
    assert changed[~near].sum() <= 0.02 * changed.sum(), "pixels changed away from the drones"


def png_pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def test_live_view_shows_the_drones(chromium: Path, live_run: tuple) -> None:
    """A browser keeps the live page open, as a person would (its draws capped at the server's
    default frame rate); the page's own image of the scene shows the drones, points lifted to
    the cruise altitude or MuJoCo X500s at their poses (``--viewer meshcat`` on either
    backend)."""
    from meshcat import commands as mc

    from lpac_physics.viz.meshcat_scene import path
    from lpac_physics.viz.meshcat_viewer import LiveViewer, MeshcatClient, MeshcatServer
    from lpac_physics.viz.observer import VizObserver

    scenario, field, starts = live_run
    with MeshcatServer() as server, watching(server.web_url, SIZE):
        assert server.max_fps == 10.0
        client = MeshcatClient(server.zmq_url)
        live = LiveViewer(server.zmq_url)
        with VizObserver([live]) as observer:
            result = run_with(observer, scenario, field, starts)
        assert live.frames >= 2  # the first step and the last at least
        where = np.column_stack([result.final_positions_m, np.full(8, 20.0)])
        # The page gets the scene over its WebSocket as it comes; on a loaded machine the first
        # images may come before all of it has arrived, so it is asked again for a while.
        deadline = time.monotonic() + 30.0
        while True:
            client.send([mc.SetProperty("visible", True, path("drones"))])
            shown = png_pixels(client.capture_png())
            client.send([mc.SetProperty("visible", False, path("drones"))])
            hidden = png_pixels(client.capture_png())
            # the page's canvas: the window less what headless Chromium keeps of it
            assert shown.shape == hidden.shape and shown.shape[1] == SIZE[0]
            try:
                check_drones_drawn(shown, hidden, where, field.size_m)
                break
            except AssertionError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(1.0)
        client.close()


def test_a_run_starts_once_the_watching_page_has_drawn_its_scene(
    chromium: Path, kinematic_run: tuple
) -> None:
    """``LiveViewer.begin`` syncs after sending the scene: with a page open the sync is answered
    by that page's drawing of it; once the page is closed, by no page, at once."""
    from lpac_physics.viz.meshcat_viewer import LiveViewer, MeshcatClient, MeshcatServer
    from lpac_physics.viz.observer import VizObserver

    scenario, field, starts = kinematic_run
    with MeshcatServer() as server:
        client = MeshcatClient(server.zmq_url)
        with watching(server.web_url, SIZE):
            deadline = time.monotonic() + 60.0
            while client.sync().pages == 0:  # the page has not connected yet
                assert time.monotonic() < deadline, "the page never connected"
                time.sleep(0.2)
            live = LiveViewer(server.zmq_url)
            with VizObserver([live]) as observer:
                run_with(observer, scenario, field, starts)
            assert live.pages_synced == 1
            # SwiftShader is WebGL on the CPU: the page says so, and frames waited by that duty
            assert client.sync() == (1, 1)
            assert live.frames >= 2 and live.frames_on_cpu == live.frames
            image = png_pixels(client.capture_png())
            assert image.std() > 20  # the scene, not a blank canvas
        deadline = time.monotonic() + 30.0
        while client.sync().pages != 0:  # the server notices the closed page
            assert time.monotonic() < deadline
            time.sleep(0.2)
        client.close()


def test_served_page_caps_its_frame_rate() -> None:
    """The page the server sends runs requestAnimationFrame on a 10 frames/s timer (checked in
    the real page's source); with ``max_fps=0`` it is meshcat's page unchanged."""
    from urllib.request import urlopen

    from lpac_physics.viz.meshcat_viewer import MeshcatServer

    with MeshcatServer() as server:
        page = urlopen(server.web_url, timeout=10).read().decode()
    cap = page.index("window.requestAnimationFrame = function")
    assert "1000 / 10.0" in page and cap < page.index('src="main.min.js"')
    assert page.index("WEBGL_debug_renderer_info") < page.index('src="main.min.js"')
    with MeshcatServer(max_fps=0) as server:
        page = urlopen(server.web_url, timeout=10).read().decode()
    assert "window.requestAnimationFrame = function" not in page
    assert "WEBGL_debug_renderer_info" in page and "lpac-sync" in page
    with pytest.raises(ValueError, match="max_fps"):
        MeshcatServer(max_fps=-1)


ANTIALIAS_PROBE = """<html><head>SCRIPT</head><body><script>
const gl = document.createElement("canvas").getContext("webgl", {antialias: true});
document.body.setAttribute("data-antialias", String(gl.getContextAttributes().antialias));
</script></body></html>"""


def test_the_served_page_turns_off_multisampling_on_software_webgl(
    chromium: Path, tmp_path: Path
) -> None:
    """In this Chromium (WebGL on the CPU, SwiftShader) the page's script makes contexts
    without multisampling; without the script the same request gets it."""
    from lpac_physics.viz.meshcat_server import SOFTWARE_GL_SCRIPT

    def antialias(script: str) -> str:
        return probed(tmp_path, ANTIALIAS_PROBE, script, "data-antialias")

    assert antialias("") == "true"
    assert antialias(SOFTWARE_GL_SCRIPT) == "false"


def probed(tmp_path: Path, probe: str, script: str, attribute: str,
           extra: tuple[str, ...] = ()) -> str:  # fmt: skip
    """The ``attribute`` a probe page (``SCRIPT`` in its head replaced by ``script``) sets on
    its body, as Chromium, run with ``extra`` flags, leaves its DOM."""
    page = tmp_path / "probe.html"
    page.write_text(probe.replace("SCRIPT", script), encoding="utf-8")
    return dump_dom(page.as_uri(), extra).split(f'{attribute}="')[1].split('"')[0]


RATIO_PROBE = """<html><head>SCRIPT</head><body><script>
document.body.setAttribute("data-ratio", String(window.devicePixelRatio));
</script></body></html>"""

AREA_PROBE = """<html><head>SCRIPT</head><body><script>
document.body.setAttribute("data-area", window.innerWidth + "x" + window.innerHeight);
</script></body></html>"""

# a stand-in for meshcat's viewer: records the ratio the page's resize listener sets
RESIZE_PROBE = """<html><head>SCRIPT</head><body><script>
window.viewer = {renderer: {setPixelRatio: function (r) {
  document.body.setAttribute("data-set", String(r));
}}};
document.body.setAttribute("data-set", "none");
window.dispatchEvent(new Event("resize"));
</script></body></html>"""


def test_the_served_page_draws_a_pixel_per_css_pixel_on_software_webgl(
    chromium: Path, tmp_path: Path
) -> None:
    """On a screen of pixel ratio 2 (Chromium's ``--force-device-scale-factor``), the page's
    script makes this Chromium's page (WebGL on the CPU) read a ratio of 1; without it, 2. And
    the served page itself, with meshcat's canvas, is sized so, unless the server keeps the
    full resolution."""
    from lpac_physics.viz.meshcat_server import PIXEL_RATIO_SCRIPT, SOFTWARE_GL_SCRIPT

    screen = ("--window-size=600,400", "--force-device-scale-factor=2",
              "--virtual-time-budget=3000")  # fmt: skip

    def ratio(script: str) -> str:
        return probed(tmp_path, RATIO_PROBE, script, "data-ratio", screen)

    assert ratio("") == "2"
    assert ratio(PIXEL_RATIO_SCRIPT) == "1"
    assert ratio(SOFTWARE_GL_SCRIPT + PIXEL_RATIO_SCRIPT) == "1"  # the check is made once
    assert canvas_scale(screen) == 1.0
    assert canvas_scale(screen, full_resolution_on_cpu=True) == 2.0


def test_the_served_page_fills_at_most_its_pixel_budget_on_software_webgl(
    chromium: Path, tmp_path: Path
) -> None:
    """In a window of more than ``CPU_MAX_PIXELS`` CSS pixels (at a screen ratio of 1) this
    Chromium's page reads the ratio that fills the budget; in a 900 x 600 one, below it, 1. The
    served page's canvas is sized so unless the server keeps the full resolution, and the page
    sets the ratio again when the window is resized."""
    from lpac_physics.viz.meshcat_server import CPU_MAX_PIXELS, PIXEL_RATIO_SCRIPT

    large = ("--window-size=1800,1200", "--virtual-time-budget=3000")
    budget = ("--window-size=900,600", "--virtual-time-budget=3000")
    width, height = (int(v) for v in probed(tmp_path, AREA_PROBE, "", "data-area", large)
                     .split("x"))  # fmt: skip
    assert width * height > 3 * CPU_MAX_PIXELS, (width, height)  # the flag sized the window
    fill = math.sqrt(CPU_MAX_PIXELS / (width * height))
    read = float(probed(tmp_path, RATIO_PROBE, PIXEL_RATIO_SCRIPT, "data-ratio", large))
    assert read == pytest.approx(fill, rel=1e-9)
    assert probed(tmp_path, RATIO_PROBE, PIXEL_RATIO_SCRIPT, "data-ratio", budget) == "1"
    assert probed(tmp_path, RATIO_PROBE, "", "data-ratio", large) == "1"
    assert float(probed(tmp_path, RESIZE_PROBE, PIXEL_RATIO_SCRIPT, "data-set",
                        large)) == pytest.approx(fill, rel=1e-9)  # fmt: skip
    assert probed(tmp_path, RESIZE_PROBE, "", "data-set", large) == "none"
    # three.js sizes the canvas to whole pixels
    assert canvas_scale(large) == pytest.approx(fill, abs=2 / width)
    assert canvas_scale(large, full_resolution_on_cpu=True) == 1.0


def canvas_scale(screen: tuple[str, ...], **server: bool) -> float:
    """The served page's canvas pixels per CSS pixel, in Chromium run with ``screen`` flags,
    from a ``MeshcatServer(**server)``."""
    from lpac_physics.viz.meshcat_viewer import MeshcatServer

    with MeshcatServer(**server) as s:
        page = dump_dom(s.web_url, screen)
    canvas = page[page.index("<canvas"):].split(">")[0]
    width = float(canvas.split(' width="')[1].split('"')[0])
    css = float(canvas.split("width: ")[1].split("px")[0])
    return width / css


class NoInternet:
    """A local HTTP proxy that records what the browser asks it for and refuses it all.

    Each connection is answered on a thread of its own with a 403, at once, so that a browser's
    idle connections cannot hold up the requests behind them and a refused request fails with
    an answer.
    """

    # Chromium's own background services (time, updates, sign-in, optimisation hints) live
    # under these domains; a page under test must not name them (checked), so a request of
    # the page's cannot hide among them
    BROWSER_DOMAINS = ("google.com", "googleapis.com", "gvt1.com", "gstatic.com")
    REFUSAL = b"HTTP/1.1 403 Forbidden\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"

    def __init__(self) -> None:
        self.requests: list[str] = []
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = self._server.getsockname()[1]
        threading.Thread(target=self._serve, daemon=True).start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self._server.accept()
            except OSError:
                return
            threading.Thread(target=self._refuse, args=(conn,), daemon=True).start()

    def _refuse(self, conn: socket.socket) -> None:
        with conn:
            conn.settimeout(5.0)
            try:
                request = conn.recv(400).decode(errors="replace").split("\r\n")[0]
                if request:
                    self.requests.append(request)
                conn.sendall(self.REFUSAL)
            except OSError:
                pass

    def page_requests(self) -> list[str]:
        def host(request: str) -> str:
            target = request.split(" ")[1] if " " in request else request
            return target.split("://")[-1].split("/")[0].split(":")[0]

        return [r for r in self.requests
                if not any(host(r) == d or host(r).endswith("." + d)
                           for d in self.BROWSER_DOMAINS)]  # fmt: skip

    def saw(self, host: str) -> bool:
        return any(host in r for r in self.page_requests())

    def flags(self) -> tuple[str, ...]:
        return (f"--proxy-server=http://127.0.0.1:{self.port}", "--proxy-bypass-list=<-loopback>")

    def close(self) -> None:
        self._server.close()


def test_replay_opens_offline_and_shows_the_drones(
    chromium: Path, kinematic_run: tuple, tmp_path: Path
) -> None:
    from lpac_physics.viz.observer import VizObserver
    from lpac_physics.viz.replay import ReplayRecorder

    scenario, field, starts = kinematic_run
    recorder = ReplayRecorder(tmp_path / "replay.html")
    with VizObserver([recorder]) as observer:
        result = run_with(observer, scenario, field, starts)
    page = recorder.written[0]
    html = page.read_text()
    assert not any(d in html for d in NoInternet.BROWSER_DOMAINS)
    hidden_page = tmp_path / "replay-hidden.html"
    hidden_page.write_text(html.replace("viewer.gui.open();", HIDE_DRONES + "\nviewer.gui.open();"))
    proxy = NoInternet()
    try:
        # 20 steps at 10x real time: a 0.4 s animation, over (clamped at the end) well within
        shown = screenshot(page.as_uri(), tmp_path / "replay.png", SIZE, extra=proxy.flags())
        assert proxy.page_requests() == [], f"the replay page fetched {proxy.page_requests()}"
        hidden = screenshot(hidden_page.as_uri(), tmp_path / "replay-hidden.png", SIZE)
        # the check can fail: a page that loads a remote image is seen by the proxy
        fetching = tmp_path / "fetching.html"
        fetching.write_text('<html><body><img src="http://example.com/a.png"></body></html>')
        # opened in real time and watched from the proxy's side: a headless screenshot of a
        # page whose image is refused has hung past its timeout (CI, once in many runs)
        with watching(fetching.as_uri(), (200, 200), proxy.flags()):
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and not proxy.saw("example.com"):
                time.sleep(0.2)
        assert proxy.saw("example.com"), f"the proxy saw only {proxy.requests}"
    finally:
        proxy.close()
    where = np.column_stack([result.final_positions_m, np.full(8, 20.0)])
    check_drones_drawn(shown, hidden, where, field.size_m)


def test_live_tiles_sent_as_pixels_look_like_their_pngs(
    chromium: Path, kinematic_run: tuple, tmp_path: Path
) -> None:
    """The live view sends sensed tiles as raw pixels (a DataTexture, which three.js stores
    bottom row first), the replay as PNGs: in a browser the sensed area looks the same both
    ways, and not like the ground alone."""
    from meshcat import commands as mc

    from lpac_physics.viz.frames import FrameBuilder, ViewRun, ViewStyle
    from lpac_physics.viz.meshcat_scene import path, setup_commands, tile_object
    from lpac_physics.viz.observer import capture, drawn_positions
    from lpac_physics.viz.replay import replay_html

    scenario, field, starts = kinematic_run
    snaps = []

    class Last:
        def on_start(self, run) -> None:
            self.view = ViewRun.of(run)
            self.history = np.zeros((run.steps + 1, 8, 3))

        def on_step(self, state) -> None:
            self.history[state.step] = drawn_positions(state, 20.0)
            snaps.append(capture(state, self.history[state.step], self.history))

        def on_end(self, result) -> None:
            pass

    last = Last()
    run_with(last, scenario, field, starts)
    builder = FrameBuilder(last.view, ViewStyle())
    hide = [mc.SetProperty("visible", False, path("drones"))]
    tiles = builder.update(snaps[-1]).tiles
    assert len(tiles) >= 2
    images = {}
    for name, as_png in (("pixels", False), ("png", True), ("ground", None)):
        commands = setup_commands(builder.setup) + hide
        if as_png is not None:
            commands += [mc.SetObject(tile_object(t, as_png), path=path("sensed", t.name))
                         for t in tiles]  # fmt: skip
        page = tmp_path / f"{name}.html"
        page.write_text(replay_html(commands, name), encoding="utf-8")
        images[name] = screenshot(page.as_uri(), tmp_path / f"{name}.png", SIZE).astype(int)
    differ = lambda a, b: (np.abs(a - b).sum(axis=2) > 30).mean()  # noqa: E731
    assert differ(images["pixels"], images["ground"]) > 0.05  # the tiles are drawn
    assert differ(images["pixels"], images["png"]) < 0.005  # where the PNGs are
