"""The Meshcat server bound to 127.0.0.1 only: ``python -m lpac_physics.viz.meshcat_server``.

meshcat's own ``ZMQWebSocketBridge`` binds its ZeroMQ socket to the host it is given but calls
tornado's ``Application.listen(port)`` without an address, which listens on every interface.
Here the HTTP/WebSocket application always listens on 127.0.0.1, so the viewer is reachable
from this machine only (forward the port, e.g. ``ssh -L 7000:127.0.0.1:7000``, to view it from
another). It prints ``zmq_url=...`` and ``web_url=...`` lines, like meshcat's server, and serves
until it is terminated.

A ``sync`` request (one frame: ``sync``) is this server's own: it asks every connected page to
answer once it has drawn the scene as it stands, and answers, as two ASCII numbers, how many
did within ``SYNC_TIMEOUT_S`` and how many of those render WebGL on the CPU (``"2 1"``; ``"0 0"``
at once when none is connected). The page's side is ``SYNC_SCRIPT``: the server sends the text
message ``SYNC_PING``; the page, at its next draw, reads back one pixel (which waits until the
GPU, or the CPU renderer, has finished the drawing) and answers ``SYNC_PONG`` followed by
`` cpu`` or `` gpu``. The live viewer syncs after building a run's scene, so a
watching browser does its one-off work on the scene (textures, meshes) before the simulation
starts, and after each frame, so that it paces its frames by what the pages take to draw.

A ``batch`` request (frames: ``batch``, empty path, then a command's three frames, as meshcat's
own requests have them, for each command) is applied as those requests would be, in order,
and answered once. A live frame is some 40 commands; one request each made the browser get
them spread over many round trips, and redraw more than once for a frame.

The page it serves draws at most ``--max-fps`` frames a second (default 10). meshcat's page runs
its draw loop on every animation frame (60 a second); a browser that renders WebGL on the CPU
(SwiftShader, on a machine without a GPU) then spends about 0.4 of a core on it even when
nothing changes, which is taken from the simulation when both share the cores. The live view
sends at most 10 frames a second anyway (``LiveViewer``). Where WebGL is drawn on the CPU the
page also turns off multisampling (``SOFTWARE_GL_SCRIPT``) and draws one pixel per CSS pixel
on a high-density screen, fewer in a window larger than ``CPU_MAX_PIXELS``
(``PIXEL_RATIO_SCRIPT``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from lpac_physics.parallel import ignore_sigint

LOOPBACK = "127.0.0.1"
DEFAULT_MAX_FPS = 10.0
SYNC = b"sync"
BATCH = b"batch"
SYNC_TIMEOUT_S = 5.0  # a page that has not drawn the scene by then is not waited for
SYNC_PING = "lpac-sync"  # a text message; meshcat's own messages are binary
SYNC_PONG = "lpac-drawn"
# A JavaScript function of a WebGL context: whether it renders on the CPU, by the name of its
# renderer (UNMASKED_RENDERER_WEBGL): Chromium's SwiftShader, Mesa's llvmpipe and softpipe,
# "Microsoft Basic Render Driver" and the like. Both page scripts below ask it.
RENDERS_ON_CPU_JS = """function (gl) {
    const info = gl.getExtension("WEBGL_debug_renderer_info");
    const name = info ? String(gl.getParameter(info.UNMASKED_RENDERER_WEBGL)) : "";
    return /swiftshader|llvmpipe|softpipe|software|basic render/i.test(name);
  }"""

# Runs before meshcat's script: the page's WebSocket (meshcat's connection) takes the server's
# SYNC_PING text messages for itself: at the page's next draw it reads back one pixel, which
# returns once the drawing is done, then answers SYNC_PONG and whether its WebGL renders on the
# CPU, in the form meshcat's server reads a captured image in ({"type", "data"}). Everything
# else goes to meshcat's handler.
SYNC_SCRIPT = """<script>
(function () {
  const NativeWebSocket = window.WebSocket;
  const rendersOnCpu = RENDERS_ON_CPU;
  let onCpu = null;
  function drawn(socket) {
    const canvas = document.querySelector("canvas");
    const gl = canvas && (canvas.getContext("webgl2") || canvas.getContext("webgl"));
    if (gl) gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
    if (gl && onCpu === null) onCpu = rendersOnCpu(gl);
    const renderer = onCpu ? " cpu" : " gpu";
    socket.send(JSON.stringify({type: "PONG", data: "PONG" + renderer}));
  }
  function SyncingWebSocket(url, protocols) {
    const socket = new NativeWebSocket(url, protocols);
    let handler = null;
    Object.defineProperty(socket, "onmessage", {
      get: function () { return handler; },
      set: function (h) { handler = h; },
    });
    socket.addEventListener("message", function (event) {
      if (event.data === "PING") {
        window.requestAnimationFrame(function () { drawn(socket); });
      } else if (handler) {
        handler.call(socket, event);
      }
    });
    return socket;
  }
  SyncingWebSocket.prototype = NativeWebSocket.prototype;
  for (const k of ["CONNECTING", "OPEN", "CLOSING", "CLOSED"]) {
    SyncingWebSocket[k] = NativeWebSocket[k];
  }
  window.WebSocket = SyncingWebSocket;
})();
</script>
""".replace("PING", SYNC_PING).replace("PONG", SYNC_PONG).replace(
    "RENDERS_ON_CPU", RENDERS_ON_CPU_JS
)

# Runs before meshcat's script: requestAnimationFrame callbacks (meshcat's draw loop) run on a
# timer, MAX_FPS times a second, instead of on each of the display's frames; with nothing
# waiting on them the browser's compositor can idle between draws.
FRAME_CAP_SCRIPT = """<script>
(function () {
  const interval_ms = 1000 / MAX_FPS;
  window.requestAnimationFrame = function (callback) {
    return window.setTimeout(function () { callback(performance.now()); }, interval_ms);
  };
  window.cancelAnimationFrame = function (id) { window.clearTimeout(id); };
})();
</script>
"""

# Defines ``window.lpacSoftwareWebGL()``, once: whether this browser's WebGL renders on the
# CPU, asked of a throwaway context made with the native ``getContext`` (so before the scripts
# below replace it) and kept. Each script below starts with it.
SOFTWARE_CHECK_SCRIPT = """<script>
(function () {
  if (window.lpacSoftwareWebGL) return;
  const getContext = HTMLCanvasElement.prototype.getContext;
  const rendersOnCpu = RENDERS_ON_CPU;
  let software = null;
  window.lpacSoftwareWebGL = function () {
    if (software === null) {
      const gl = getContext.call(document.createElement("canvas"), "webgl");
      software = Boolean(gl) && rendersOnCpu(gl);
      const lose = gl && gl.getExtension("WEBGL_lose_context");
      if (lose) lose.loseContext();
    }
    return software;
  };
})();
</script>
""".replace("RENDERS_ON_CPU", RENDERS_ON_CPU_JS)

# Runs before meshcat's script: where WebGL is drawn on the CPU (no GPU: SwiftShader, llvmpipe),
# the page's WebGL context is made without multisampling, which there costs a few times the
# drawing of each frame; with a GPU it is left as meshcat asks (antialiased).
SOFTWARE_GL_SCRIPT = SOFTWARE_CHECK_SCRIPT + """<script>
(function () {
  const getContext = HTMLCanvasElement.prototype.getContext;
  HTMLCanvasElement.prototype.getContext = function (type, attributes) {
    if ((type === "webgl" || type === "webgl2") && window.lpacSoftwareWebGL()) {
      attributes = Object.assign({}, attributes, {antialias: false});
    }
    return getContext.call(this, type, attributes);
  };
})();
</script>
"""

# Runs before meshcat's script: where WebGL is drawn on the CPU, the page reads a device pixel
# ratio of at most 1, and less where its window has more than CPU_MAX_PIXELS CSS pixels, so it
# fills at most that many (the browser scales the canvas up). On the CPU a redraw's cost grows
# with the pixels it fills: on a screen of ratio 2 it cost up to 2.6 times the CPU, and in a
# 1920 x 1080 window up to twice (BENCHMARKS.md, 2026-12-17 and 2026-12-18). meshcat sets its
# renderer's ratio once, so the page sets it again when the window is resized (this listener
# runs before meshcat's, which then sizes the canvas at the new ratio). With a GPU the screen's
# ratio is kept.
CPU_MAX_PIXELS = 500_000  # above the 900 x 513 page of the benchmarks' 900 x 600 window
PIXEL_RATIO_SCRIPT = SOFTWARE_CHECK_SCRIPT + """<script>
(function () {
  const own = Object.getOwnPropertyDescriptor(window, "devicePixelRatio")
    || Object.getOwnPropertyDescriptor(Window.prototype, "devicePixelRatio");
  if (!own || !own.get) return;
  Object.defineProperty(window, "devicePixelRatio", {
    configurable: true,
    get: function () {
      const ratio = own.get.call(window);
      if (!window.lpacSoftwareWebGL()) return ratio;
      const area = window.innerWidth * window.innerHeight;
      return Math.min(ratio, 1, area > 0 ? Math.sqrt(MAX_PIXELS / area) : 1);
    },
  });
  window.addEventListener("resize", function () {
    const renderer = window.viewer && window.viewer.renderer;
    if (renderer && window.lpacSoftwareWebGL()) renderer.setPixelRatio(window.devicePixelRatio);
  });
})();
</script>
""".replace("MAX_PIXELS", repr(CPU_MAX_PIXELS))


def check_max_fps(max_fps: float) -> float:
    """``max_fps`` as a float if it is 0 (no cap) or in (0, 240]; else a ValueError."""
    if not (max_fps == 0 or 0 < max_fps <= 240):
        raise ValueError(f"max_fps must be 0 (no cap) or in (0, 240] frames/s, got {max_fps}")
    return float(max_fps)


def served_page(html: str, max_fps: float, multisample_on_cpu: bool = False,
                full_resolution_on_cpu: bool = False) -> str:  # fmt: skip
    """meshcat's viewer page with, injected before meshcat's own script, the frame cap unless
    ``max_fps`` is 0 (no cap), the software-WebGL script unless ``multisample_on_cpu`` and the
    pixel-ratio script unless ``full_resolution_on_cpu``."""
    marker = '<script type="text/javascript" src="main.min.js"></script>'
    if marker not in html:
        raise RuntimeError(
            "meshcat's index.html no longer loads main.min.js as expected; the page's scripts "
            "cannot be injected (check the pinned meshcat version in constraints.txt)"
        )
    cap = FRAME_CAP_SCRIPT.replace("MAX_FPS", repr(max_fps)) if max_fps else ""
    software = "" if multisample_on_cpu else SOFTWARE_GL_SCRIPT
    ratio = "" if full_resolution_on_cpu else PIXEL_RATIO_SCRIPT
    return html.replace(marker, SYNC_SCRIPT + software + ratio + cap + marker)


def make_bridge(max_fps: float = DEFAULT_MAX_FPS, multisample_on_cpu: bool = False,
                full_resolution_on_cpu: bool = False) -> Any:  # fmt: skip
    """A meshcat bridge whose ZeroMQ and HTTP sockets are both bound to 127.0.0.1 and whose
    page draws at most ``max_fps`` frames a second (0 = as often as the browser does); see
    ``served_page`` for the other two."""
    import tornado.web
    import zmq
    from meshcat.servers import zmqserver

    page = served_page(
        (Path(zmqserver.VIEWER_ROOT) / zmqserver.VIEWER_HTML).read_text(), check_max_fps(max_fps),
        multisample_on_cpu, full_resolution_on_cpu,
    )

    class LoopbackApplication(tornado.web.Application):
        def listen(self, port: int, address: str | None = None, **kwargs: Any) -> Any:
            return super().listen(port, address=LOOPBACK, **kwargs)

    class PageHandler(tornado.web.RequestHandler):
        def get(self) -> None:
            self.set_header("Content-Type", "text/html; charset=utf-8")
            self.set_header("Cache-Control", "no-store")
            self.write(page)

    class LoopbackBridge(zmqserver.ZMQWebSocketBridge):
        sync_waiting = 0  # pages yet to answer the pending sync
        sync_answered = 0
        sync_on_cpu = 0  # of those answered, pages whose WebGL renders on the CPU
        sync_timer: Any = None

        def handle_zmq(self, frames: list[bytes]) -> None:
            """Every request gets a reply: the ZeroMQ REP socket reads no further request until
            the last one is answered, so one that raised here (a first frame that is not
            UTF-8, a path that is not) would stop the live view for good."""
            try:
                self.route(frames)
            except Exception as err:
                try:
                    self.zmq_socket.send(f"error: malformed request ({type(err).__name__})"
                                         .encode())  # fmt: skip
                except zmq.ZMQError:  # it was answered before it raised
                    pass

        def route(self, frames: list[bytes]) -> None:
            if frames[0] == BATCH:
                self.zmq_socket.send(self.apply_batch(frames[2:]))
            elif frames[0] != SYNC:
                super().handle_zmq(frames)
            elif len(frames) != 1:
                self.zmq_socket.send(b"error: sync is one frame")
            elif not self.websocket_pool:
                self.zmq_socket.send(b"0 0")
            else:
                self.sync_waiting, self.sync_answered = len(self.websocket_pool), 0
                self.sync_on_cpu = 0
                for websocket in self.websocket_pool:
                    websocket.write_message(SYNC_PING)
                self.sync_timer = self.ioloop.call_later(SYNC_TIMEOUT_S, self.end_sync)

        def apply_batch(self, frames: list[bytes]) -> bytes:
            """Applies (type, path, data) triples as meshcat's bridge does one request: kept in
            its scene tree (for pages that connect later) and forwarded to the open pages."""
            commands = [frames[i : i + 3] for i in range(0, len(frames), 3)]
            if len(frames) % 3 or any(c[0].decode(errors="replace") not in
                                      zmqserver.MESHCAT_COMMANDS for c in commands):  # fmt: skip
                return b"error: a batch is (type, path, data) frames of meshcat commands"
            try:
                paths = [c[1].decode() for c in commands]
            except UnicodeDecodeError:
                return b"error: a path of the batch is not UTF-8"
            for (kind, path_bytes, data), text in zip(commands, paths, strict=True):
                path = [part for part in text.split("/") if part]
                node = zmqserver.find_node(self.tree, path)
                if not (kind == b"set_object" and node.object == data):  # meshcat's cache
                    self.forward_to_websockets((kind, path_bytes, data))
                if kind == b"set_transform":
                    node.transform = data
                elif kind == b"set_object":
                    node.object, node.properties = data, []
                elif kind == b"set_property":
                    node.properties.append(data)
                elif kind == b"set_animation":
                    node.animation = data
                elif path:  # delete
                    zmqserver.find_node(self.tree, path[:-1]).pop(path[-1], None)
                else:
                    self.tree = zmqserver.SceneTree()
            return b"ok"

        def send_image(self, data: str) -> None:
            if data not in (f"{SYNC_PONG} cpu", f"{SYNC_PONG} gpu"):
                super().send_image(data)
                return
            if not self.sync_waiting:  # a page that answered after the sync's timeout
                return
            self.sync_answered += 1
            self.sync_on_cpu += data.endswith(" cpu")
            if self.sync_answered == self.sync_waiting:
                self.end_sync()

        def end_sync(self) -> None:
            if self.sync_waiting:
                self.ioloop.remove_timeout(self.sync_timer)
                self.sync_waiting = 0
                # through the stream, as meshcat's send_image: this runs outside the stream's
                # receive handler, and a send on the bare socket there can swallow the edge
                # of ZeroMQ's file descriptor, so the next request would never be read
                self.zmq_stream.send(f"{self.sync_answered} {self.sync_on_cpu}".encode())

        def make_app(self) -> tornado.web.Application:
            return LoopbackApplication([
                (r"/static/(?:index\.html)?", PageHandler),
                (r"/static/(.*)", zmqserver.StaticFileHandlerNoCache,
                 {"path": zmqserver.VIEWER_ROOT, "default_filename": zmqserver.VIEWER_HTML}),
                (r"/", zmqserver.WebSocketHandler, {"bridge": self}),
            ])  # fmt: skip

    return LoopbackBridge(host=LOOPBACK)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Meshcat server on 127.0.0.1")
    parser.add_argument("--max-fps", type=float, default=DEFAULT_MAX_FPS,
                        help="frames a second the page draws at most (0 = no cap)")  # fmt: skip
    parser.add_argument("--multisample-on-cpu", action="store_true",
                        help="keep multisampling where WebGL runs on the CPU (slower)")  # fmt: skip
    parser.add_argument("--full-resolution-on-cpu", action="store_true",
                        help="draw at the screen's pixel ratio where WebGL runs on the CPU, "
                        "whatever the window's size (slower on a high-density screen or in a "
                        "large window)")  # fmt: skip
    parser.add_argument("--ignore-sigint", action="store_true",
                        help="ignore Ctrl-C: a parent that started this with SIGINT blocked "
                        "handles it and terminates the server")  # fmt: skip
    args = parser.parse_args(argv)
    if args.ignore_sigint:
        ignore_sigint()
    try:
        bridge = make_bridge(args.max_fps, args.multisample_on_cpu, args.full_resolution_on_cpu)
    except ValueError as error:
        parser.error(str(error))
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={bridge.web_url}", flush=True)
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
