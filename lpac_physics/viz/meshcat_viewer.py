"""The live Meshcat view: a loopback-only server process, a client, and the live frame sink.

``MeshcatServer`` runs ``lpac_physics.viz.meshcat_server`` (HTTP/WebSocket and ZeroMQ on
127.0.0.1 only) in its own process, so serving browsers costs the simulation nothing.
``LiveViewer`` runs a ``MeshcatSink`` (the frames' building and sending) in a drawing process
of its own, so that the run loop only copies snapshots; it paces its frames so that drawing,
waiting for the pages to show a frame, and the loop time the frames cost (measured on the
loop's steps) each keep to a share of the time (``drawing_process.Pacing``), whatever a frame
costs.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from functools import partial
from typing import Any, NamedTuple

from lpac_physics.parallel import sigint_blocked
from lpac_physics.viz.drawing_process import DEFAULT_PACING, DrawingProcess, Pacing
from lpac_physics.viz.frames import FrameBuilder, FrameUpdate, Snapshot, ViewRun, ViewStyle
from lpac_physics.viz.meshcat_server import BATCH, DEFAULT_MAX_FPS, SYNC, check_max_fps

SERVER_START_TIMEOUT_S = 30.0
REPLY_TIMEOUT_MS = 10_000
TRAIL_MERGE_FANOUT = 8  # trajectory objects of one size merged into one (``TrailObjects``)


class ViewerError(RuntimeError):
    """The viewer's server could not be started or stopped answering."""


class MeshcatServer:
    """The loopback Meshcat server in a child process; ``web_url`` is what a browser opens.

    Args:
      max_fps: frames a second its page draws at most (0 = no cap; see ``meshcat_server``).
      multisample_on_cpu: keep the page's multisampling where WebGL runs on the CPU.
      full_resolution_on_cpu: keep the screen's pixel ratio where WebGL runs on the CPU (by
        default such a page draws one pixel per CSS pixel, and at most
        ``meshcat_server.CPU_MAX_PIXELS`` in all).
    """

    def __init__(self, max_fps: float = DEFAULT_MAX_FPS, multisample_on_cpu: bool = False,
                 full_resolution_on_cpu: bool = False) -> None:  # fmt: skip
        self.max_fps = check_max_fps(max_fps)
        self.multisample_on_cpu = multisample_on_cpu
        self.full_resolution_on_cpu = full_resolution_on_cpu
        self.zmq_url = ""
        self.web_url = ""
        self._proc: subprocess.Popen[bytes] | None = None

    def start(self) -> MeshcatServer:
        if self._proc is not None:
            return self
        # a terminal's Ctrl-C reaches the whole process group: the server starts with SIGINT
        # blocked and then ignores it (a SIGINT while it imports would end it with a fatal
        # error of its own); the caller handles it and closes the server
        cmd = [sys.executable, "-u", "-m", "lpac_physics.viz.meshcat_server",
               "--max-fps", repr(self.max_fps), "--ignore-sigint"]  # fmt: skip
        if self.multisample_on_cpu:
            cmd.append("--multisample-on-cpu")
        if self.full_resolution_on_cpu:
            cmd.append("--full-resolution-on-cpu")
        try:
            with sigint_blocked():
                proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                        stdin=subprocess.DEVNULL, env=dict(os.environ))  # fmt: skip
        except OSError as error:
            raise ViewerError(f"could not start the Meshcat server ({' '.join(cmd)}): {error}") \
                from error
        self._proc = proc
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(
            proc.stdout.readline().decode().strip() for _ in range(2)), daemon=True)  # fmt: skip
        reader.start()
        reader.join(SERVER_START_TIMEOUT_S)
        urls = dict(line.split("=", 1) for line in lines if "=" in line)
        if "zmq_url" not in urls or "web_url" not in urls:
            self.close()
            raise ViewerError(
                f"the Meshcat server did not start within {SERVER_START_TIMEOUT_S:.0f} s "
                f"(it printed {lines!r}); check that meshcat is installed: "
                "pip install -c constraints.txt meshcat"
            )
        self.zmq_url, self.web_url = urls["zmq_url"], urls["web_url"]
        return self

    @property
    def pid(self) -> int | None:
        """The server process's id (None when not started)."""
        return None if self._proc is None else self._proc.pid

    def close(self) -> None:
        if self._proc is None:
            return
        self._proc.terminate()
        try:
            self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        if self._proc.stdout is not None:
            self._proc.stdout.close()
        self._proc = None

    def __enter__(self) -> MeshcatServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _capture_frames() -> list[bytes]:
    """meshcat's ``capture_image`` request (the server forwards the packed command to pages)."""
    from meshcat.commands import CaptureImage

    from lpac_physics.viz.meshcat_scene import pack

    return [b"capture_image", b"", pack(CaptureImage().lower())]


class PagesDrawn(NamedTuple):
    """A sync's answer (``MeshcatClient.sync``): the pages that drew the scene in time, and how
    many of them render WebGL on the CPU (so share the cores with whatever else runs here)."""

    pages: int
    on_cpu: int


class MeshcatClient:
    """Sends Meshcat commands to a server's ZeroMQ socket (one request/reply each)."""

    def __init__(self, zmq_url: str) -> None:
        import zmq

        self._context = zmq.Context.instance()
        self._socket = self._context.socket(zmq.REQ)
        self._socket.setsockopt(zmq.RCVTIMEO, REPLY_TIMEOUT_MS)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.connect(zmq_url)
        self.zmq_url = zmq_url
        self.commands_sent = 0

    def _request(self, frames: list[bytes], unanswered: str) -> bytes:
        """Sends one request and returns the reply; ``unanswered`` is the error's message if
        none comes, with ``TIMEOUT`` standing for the reply timeout."""
        import zmq

        self._socket.send_multipart(frames)
        try:
            return self._socket.recv()
        except zmq.Again:
            timeout = f"{REPLY_TIMEOUT_MS / 1000:.0f} s"
            raise ViewerError(unanswered.replace("TIMEOUT", timeout)) from None

    def send(self, commands: list[Any]) -> None:
        """Sends the commands as one request (the server's ``batch``): applied in order, they
        reach an open page together."""
        from lpac_physics.viz.meshcat_scene import command_frames

        if not commands:
            return
        frames = [BATCH, b""]
        for command in commands:
            frames += command_frames(command)
        reply = self._request(frames, f"the Meshcat server at {self.zmq_url} did not answer "
                                      "within TIMEOUT; was it stopped?")  # fmt: skip
        if reply != b"ok":
            refusal = reply.decode(errors="replace")
            raise ViewerError(f"the Meshcat server refused the commands: {refusal}")
        self.commands_sent += len(commands)

    def capture_png(self) -> bytes:
        """A PNG of what a connected browser's page shows now (meshcat's ``capture_image``: the
        page draws its scene and sends the image back). Waits up to the reply timeout for a
        browser to be connected."""
        return self._request(_capture_frames(),
                             "no browser sent an image within TIMEOUT; open the viewer's page "
                             "first (this client cannot send more commands now)")  # fmt: skip

    def sync(self) -> PagesDrawn:
        """Waits until every connected page has drawn the scene sent so far (at most the
        server's ``SYNC_TIMEOUT_S``); returns how many did (none at once when none is open)."""
        reply = self._request([SYNC], f"the Meshcat server at {self.zmq_url} did not answer a "
                                      "sync within TIMEOUT; was it stopped?")  # fmt: skip
        try:
            pages, on_cpu = (int(n) for n in reply.split())
        except ValueError:
            raise ViewerError(f"the server at {self.zmq_url} answered a sync with {reply!r}, "
                              "not two counts: is it lpac-physics's Meshcat server "
                              "(MeshcatServer, python -m lpac_physics.viz.meshcat_server)?"
                              ) from None  # fmt: skip
        return PagesDrawn(pages, on_cpu)

    def scene_html(self) -> str:
        """The server's current scene as one static HTML page (meshcat's ``get_scene``)."""
        self._socket.send(b"get_scene")
        return self._socket.recv().decode()

    def close(self) -> None:
        self._socket.close()


class TrailObjects:
    """Which trajectory objects a page has, each covering the steps [start, stop], merged
    log-structured: when ``fanout`` objects of one level have accumulated, they are replaced by
    one object of the next level (rebuilt from the history). A page then draws at most
    ``fanout - 1`` objects per level, O(log frames) draw calls, and each step's segments are
    re-sent once per level, not with every merge of the whole path."""

    def __init__(self, fanout: int = TRAIL_MERGE_FANOUT) -> None:
        if fanout < 2:
            raise ValueError(f"fanout must be >= 2, got {fanout}")
        self.fanout = fanout
        self.levels: list[list[tuple[str, int, int]]] = []
        self._made = 0

    def add(self, start: int, stop: int) -> tuple[list[str], list[tuple[str, int, int]]]:
        """A new piece over steps [start, stop]: returns (names to delete, objects to create
        as (name, start, stop)), a piece merged at once not created at all."""
        created = [self._new(0, start, stop)]
        deleted: list[str] = []
        level = 0
        while len(self.levels[level]) == self.fanout:
            group, self.levels[level] = self.levels[level], []
            deleted += [name for name, _, _ in group]
            created.append(self._new(level + 1, group[0][1], group[-1][2]))
            level += 1
        gone = set(deleted)
        return ([n for n in deleted if n not in {c[0] for c in created}],
                [c for c in created if c[0] not in gone])  # fmt: skip

    def _new(self, level: int, start: int, stop: int) -> tuple[str, int, int]:
        self._made += 1
        if level == len(self.levels):
            self.levels.append([])
        made = (f"p{self._made}", start, stop)
        self.levels[level].append(made)
        return made


class MeshcatSink:
    """The ``drawing_process.ProcessSink`` that draws on a Meshcat server (``LiveViewer``'s): the
    scene is rebuilt for each controller's run, then updated in place (drones posed, layers
    replaced, trajectory pieces added and merged, changed sensed tiles replaced). The rebuild
    waits for the pages watching to draw it (``MeshcatClient.sync``), so a browser on the same
    cores does its one-off work on the scene before the run's loop, not during it; the scene
    comes with specks drawn with the materials only a later frame has
    (``meshcat_scene.warm_up_commands``), for the same reason."""

    def __init__(self, client: MeshcatClient, style: ViewStyle) -> None:
        self.client = client
        self.style = style
        self.pages_synced = 0  # pages that had drawn the last run's scene before it started
        self.viewers_on_cpu = False  # whether a page that drew the last frame renders on the CPU
        self.viewers = 0  # pages that drew the last frame
        self._trail = TrailObjects()
        self._trail_step = 0

    @classmethod
    def connect(cls, zmq_url: str, style: ViewStyle) -> MeshcatSink:
        return cls(MeshcatClient(zmq_url), style)

    def close(self) -> None:
        self.client.close()

    def begin(self, run: ViewRun, builder: FrameBuilder) -> None:
        from lpac_physics.viz.meshcat_scene import setup_commands, warm_up_commands

        self.client.send(setup_commands(builder.setup) + warm_up_commands(builder.overlay.tile_px))
        # a watching page builds the scene now, not while the simulation runs
        self.pages_synced = self.client.sync().pages
        self._trail = TrailObjects()
        self._trail_step = 0

    def frame(self, update: FrameUpdate, snap: Snapshot, builder: FrameBuilder) -> float:
        """Sends the frame and waits for the open pages to draw it; returns that wait (s)."""
        from meshcat import commands as mc

        from lpac_physics.viz.meshcat_scene import frame_commands, lines_object, path

        commands = frame_commands(update, None)  # trajectories: ``TrailObjects``
        if len(update.trail.segments):
            deleted, created = self._trail.add(self._trail_step, update.step)
            commands += [mc.Delete(path("trajectories", name)) for name in deleted]
            for name, start, stop in created:
                lines = (update.trail if (start, stop) == (self._trail_step, update.step)
                         else builder.trail_between(snap.history, start, stop))
                commands.append(mc.SetObject(lines_object(lines),
                                             path=path("trajectories", name)))  # fmt: skip
        self._trail_step = update.step
        self.client.send(commands)
        start = time.monotonic()
        drawn = self.client.sync()  # the pages have drawn it: paces the next frame
        self.viewers, self.viewers_on_cpu = drawn.pages, drawn.on_cpu > 0  # (``DrawingProcess``)
        return time.monotonic() - start


class LiveViewer(DrawingProcess):
    """The live sink of ``--viewer meshcat``: a ``MeshcatSink`` in a drawing process of its own
    (``drawing_process``), fed snapshots by the run loop.

    Args:
      zmq_url: the Meshcat server (``MeshcatServer.zmq_url``).
      style: drawing options.
      pacing: the frame pacing (``drawing_process.Pacing``): after each frame the drawing
        process waits until the open pages have drawn it (``MeshcatClient.sync``), and the
        next frame waits in proportion to that, to its own drawing and to the run loop's
        time the frame cost (``loop_loss``).
    """

    def __init__(self, zmq_url: str, style: ViewStyle | None = None,
                 pacing: Pacing = DEFAULT_PACING) -> None:  # fmt: skip
        self.style = style or ViewStyle()
        super().__init__(partial(MeshcatSink.connect, zmq_url, self.style), pacing)
