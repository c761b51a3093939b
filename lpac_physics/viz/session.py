"""What ``run --viewer meshcat`` / ``--record FILE.html`` assemble: the server, the sinks and the
observer, opened and closed together."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from lpac_physics.errors import MissingPackageError
from lpac_physics.viz.observer import FrameSink, LiveSink, VizObserver

if TYPE_CHECKING:
    from lpac_physics.viz.meshcat_viewer import LiveViewer
    from lpac_physics.viz.replay import ReplayRecorder

VIEWERS = ("meshcat",)


@dataclass(frozen=True)
class VizSession:
    observer: VizObserver
    web_url: str | None  # the live view's address (None without --viewer)
    recorder: ReplayRecorder | None  # its ``written`` files; None without --record
    live: LiveViewer | None = None  # its frame counts, once closed; None without --viewer


def live_view_line(frames: int, frames_on_cpu: int, loop_loss: float | None = None,
                   copying: float | None = None) -> str:  # fmt: skip
    """What ``run`` prints of the live view once it is closed: the frames drawn, the loop time
    the view cost as it measured it (fractions; None: not measured): ``loop_loss``, what its
    frames cost the loop's steps (``DrawingProcess.loop_loss_fraction``), and ``copying``, the
    observer's own time on the loop's thread (``VizObserver.step_fraction``); and, when a page
    drew the frames with WebGL on the CPU, that it shares the simulation's cores and how to
    keep it to idle ones."""
    line = f"viewer: {frames} frame{'s' * (frames != 1)} drawn live"
    if loop_loss is not None and copying is not None:
        line += (f", costing the run's loop {100 * (loop_loss + copying):.1f} % of its time "
                 f"(measured: {100 * loop_loss:.1f} % its frames, {100 * copying:.1f} % "
                 "copying the run's state)")
    elif loop_loss is not None:
        line += f", costing the run's loop {100 * loop_loss:.1f} % of its time (measured)"
    elif copying is not None:
        line += (f", costing the run's loop {100 * copying:.1f} % of its time copying its "
                 "state (measured; its frames' cost was not)")
    if frames_on_cpu:
        line += ("; the page renders WebGL on the CPU, sharing this machine's cores with the "
                 "simulation (on Linux, `chrt --idle 0 <browser> URL` runs it on idle cores only)")
    return line


@contextmanager
def open_viz(viewer: str | None, record: str | Path | None) -> Iterator[VizSession | None]:
    """The live viewer and/or the replay recorder as one observer; None when neither is asked.
    On exit the queued frames are drawn, replays written and the server stopped."""
    if viewer is None and record is None:
        yield None
        return
    if viewer is not None and viewer not in VIEWERS:
        raise ValueError(f"unknown viewer {viewer!r}; choose one of {', '.join(VIEWERS)}")
    try:
        import meshcat  # noqa: F401
        import msgpack  # noqa: F401
    except ImportError as error:
        raise MissingPackageError(
            f"the viewer needs the {error.name} package: "
            f"pip install -c constraints.txt {error.name}"
        ) from error
    from lpac_physics.viz.meshcat_viewer import LiveViewer, MeshcatServer
    from lpac_physics.viz.replay import ReplayRecorder

    with ExitStack() as stack:
        sinks: list[FrameSink | LiveSink] = []
        url, live = None, None
        recorder = ReplayRecorder(record) if record is not None else None
        if viewer is not None:
            server = stack.enter_context(MeshcatServer())
            live = LiveViewer(server.zmq_url)
            stack.callback(live.close)
            sinks.append(live)
            url = server.web_url
        if recorder is not None:
            sinks.append(recorder)
        observer = stack.enter_context(VizObserver(sinks))
        yield VizSession(observer, url, recorder, live)
