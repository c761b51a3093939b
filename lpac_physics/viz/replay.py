"""A run recorded as one self-contained HTML page: the Meshcat viewer's script and the scene,
inline, with an animation (play, pause, a time slider) over the recorded steps.

The page loads nothing: the viewer's JavaScript, every texture (data: URLs) and every command
(base64 msgpack, decoded in order by an inline script) are in the file, so it opens offline.
Drones are animated by pose tracks. Layers that change (Voronoi, links, footprints, each
sensed tile) are one object per recorded version, each with a visibility track that shows it
from its step until the next version; trajectory pieces appear at their step and stay.
"""

from __future__ import annotations

import base64
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lpac_physics.atomic import write_text_atomic
from lpac_physics.viz.frames import FrameBuilder, FrameUpdate, Snapshot, ViewRun, ViewStyle

if TYPE_CHECKING:
    from lpac_physics.sim.runner import ControllerResult

MAX_KEYFRAMES = 150
PLAYBACK_SPEED = 10.0  # simulated seconds per second of replay
REPLAY_STYLE = ViewStyle(overlay_max_px=256, tile_px=32, ground_max_px=512)


def viewer_script() -> str:
    """The Meshcat viewer's bundled JavaScript (three.js included), from the meshcat package."""
    import meshcat

    script = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"
    if not script.is_file():
        raise FileNotFoundError(f"Meshcat's viewer script is missing: {script}; reinstall "
                                "meshcat: pip install -c constraints.txt meshcat")
    return script.read_text(encoding="utf-8")


def replay_path(template: Path, controller: str, controllers: tuple[str, ...]) -> Path:
    """``template`` itself for a single controller, else ``<stem>-<controller>.html`` (the
    controller name made file-safe)."""
    if len(controllers) <= 1:
        return template
    safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", controller).strip("_") or "controller"
    return template.with_name(f"{template.stem}-{safe}{template.suffix or '.html'}")


@dataclass
class _Visibility:
    """One object's visibility keys: (step, visible), starting hidden at step 0."""

    path: Any
    keys: list[tuple[int, bool]]


class ReplayRecorder:
    """The recording ``FrameSink``: one HTML file per controller run.

    Args:
      path: the file to write (see ``replay_path`` for several controllers).
      max_keyframes: frames recorded per run at most (every ceil(steps / max) steps).
      playback_speed: simulated seconds per second of replay.
      style: drawing options (coarser textures than live, to keep the file small).
    """

    live = False

    def __init__(
        self, path: str | Path, max_keyframes: int = MAX_KEYFRAMES,
        playback_speed: float = PLAYBACK_SPEED, style: ViewStyle = REPLAY_STYLE,
    ) -> None:  # fmt: skip
        if max_keyframes < 2:
            raise ValueError(f"max_keyframes must be >= 2, got {max_keyframes}")
        if not playback_speed > 0:
            raise ValueError(f"playback_speed must be > 0, got {playback_speed}")
        self.path = Path(path)
        if self.path.suffix.lower() not in (".html", ".htm"):
            raise ValueError(f"--record needs an .html file name, got {self.path}")
        self.max_keyframes = int(max_keyframes)
        self.playback_speed = float(playback_speed)
        self.style = style
        self.written: list[Path] = []
        self._reset()

    def _reset(self) -> None:
        self._commands: list[Any] = []
        self._poses: list[tuple[int, np.ndarray]] = []
        self._shown: dict[str, _Visibility] = {}  # layer or tile name -> its current version
        self._hidden: list[_Visibility] = []
        self._run: ViewRun | None = None

    def every(self, steps: int) -> int:
        """Steps between recorded frames."""
        return max(1, -(-steps // (self.max_keyframes - 1)))

    def wants(self, step: int, steps: int, now_s: float) -> bool:
        return step % self.every(steps) == 0 or step == steps

    def begin(self, run: ViewRun, builder: FrameBuilder) -> None:
        from lpac_physics.viz.meshcat_scene import setup_commands

        self._reset()
        self._run = run
        self._commands.extend(setup_commands(builder.setup))

    def frame(self, update: FrameUpdate, snap: Snapshot, builder: FrameBuilder) -> None:
        from meshcat import commands as mc

        from lpac_physics.viz.meshcat_scene import lines_object, path, tile_object

        step = update.step
        self._poses.append((step, update.drone_poses))
        versions = [(name, path(name, f"s{step}"), lines_object(getattr(update, name)))
                    for name in ("voronoi", "links", "footprints")]  # fmt: skip
        versions += [(f"sensed/{t.name}", path("sensed", t.name, f"s{step}"),
                      tile_object(t, as_png=True)) for t in update.tiles]  # fmt: skip
        for key, p, obj in versions:
            self._commands.append(mc.SetObject(obj, path=p))
            before = self._shown.get(key)
            if before is not None:
                before.keys.append((step, False))
                self._hidden.append(before)
            self._shown[key] = _Visibility(p, [(0, False), (step, True)] if step else [(0, True)])
        if len(update.trail.segments):
            p = path("trajectories", f"s{step}")
            self._commands.append(mc.SetObject(lines_object(update.trail), path=p))
            self._hidden.append(_Visibility(p, [(0, False), (step, True)]))

    def end(self, result: ControllerResult) -> None:
        run = self._run
        if run is None:
            return
        fps = self.playback_speed / run.scenario.control.dt_s
        self._commands.append(self._animation(fps))
        out = replay_path(self.path, run.controller, run.scenario.run.controllers)
        out.parent.mkdir(parents=True, exist_ok=True)
        title = f"{run.scenario.name}: {run.controller}"
        write_text_atomic(out, replay_html(self._commands, title))
        self.written.append(out)
        self._reset()

    def _animation(self, fps: float) -> Any:
        from meshcat import animation as ma
        from meshcat import commands as mc

        from lpac_physics.viz.meshcat_scene import path

        anim = ma.Animation(default_framerate=fps)
        n = self._poses[0][1].shape[0] if self._poses else 0
        for i in range(n):
            clip = ma.AnimationClip(fps=fps)
            for step, poses in self._poses:
                m = poses[i]
                clip.set_property(step, "position", "vector3", m[:3, 3].tolist())
                clip.set_property(step, "quaternion", "quaternion", ma.js_quaternion(m))
            anim.clips[path("drones", f"d{i}")] = clip
        for vis in [*self._hidden, *self._shown.values()]:
            clip = ma.AnimationClip(fps=fps)
            for step, visible in vis.keys:
                clip.set_property(step, "visible", "boolean", visible)
            anim.clips[vis.path] = clip
        return mc.SetAnimation(anim, play=True, repetitions=1)


def replay_html(commands: list[Any], title: str) -> str:
    """A page that runs the Meshcat viewer on ``commands`` (in order), controls opened."""
    from lpac_physics.viz.meshcat_scene import pack

    packed = [base64.b64encode(pack(c.lower())).decode("ascii") for c in commands]
    data = json.dumps(packed)
    safe_title = re.sub(r"[<>&\"]", "_", title)
    return f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>lpac-physics replay: {safe_title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#lpac-title {{ position: absolute; left: 8px; top: 8px; font: 14px sans-serif; color: #fff;
  background: rgba(0, 0, 0, 0.45); padding: 4px 8px; }}</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="lpac-title">{safe_title} (replay: Open Controls, Animations)</div>
<script>{viewer_script()}</script>
<script id="lpac-commands" type="application/json">{data}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
for (const b64 of JSON.parse(document.getElementById("lpac-commands").textContent)) {{
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  viewer.handle_command_bytearray(bytes);
}}
viewer.gui.open();
</script>
</body>
</html>
"""
