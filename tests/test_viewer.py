"""The viewer without a browser: the run-loop hook, the drone's shapes, the overlays against
brute force, the observer's threading, the replay page and the server's bind address."""

from __future__ import annotations

import base64
import itertools
import json
import socket
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from lpac_physics.config import Scenario, load_scenario
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.registry import make_controller
from lpac_physics.sim.runner import ControllerResult, RunStart, StepState, run_controller
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs
from lpac_physics.viz import overlays
from lpac_physics.viz.scene_geometry import drone_shapes

umsgpack = pytest.importorskip("umsgpack")  # meshcat brings it

SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "px4-demo.toml"


def small_run(steps: int = 12, backend: str = "kinematic") -> tuple:
    scenario = load_scenario(SCENARIO).replace(
        **{"run.steps": steps, "run.backend": backend, "run.controllers": ("centralized-cvt",)}
    )
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    return scenario, field, initial_positions(scenario, field, robots_rng)


def run_with(observer: object | None, scenario: Scenario, field, starts) -> ControllerResult:
    controller = make_controller("centralized-cvt", scenario, field)
    return run_controller(controller, scenario, field, starts, scenario.run.steps,
                          observers=() if observer is None else (observer,))  # fmt: skip


class Recording:
    """A StepObserver that keeps what it is shown."""

    def __init__(self) -> None:
        self.starts: list[RunStart] = []
        self.steps: list[int] = []
        self.positions: list[np.ndarray] = []
        self.results: list[ControllerResult] = []

    def on_start(self, run: RunStart) -> None:
        self.starts.append(run)

    def on_step(self, state: StepState) -> None:
        self.steps.append(state.step)
        self.positions.append(state.backend.true_positions_m)

    def on_end(self, result: ControllerResult) -> None:
        self.results.append(result)


def test_observer_sees_every_step_and_changes_nothing() -> None:
    scenario, field, starts = small_run(steps=10)
    seen = Recording()
    watched = run_with(seen, scenario, field, starts)
    alone = run_with(None, scenario, field, starts)
    assert [s.steps for s in seen.starts] == [10] and seen.starts[0].controller == "centralized-cvt"
    assert seen.steps == list(range(11))
    assert seen.results == [watched]
    np.testing.assert_array_equal(seen.positions[-1], watched.final_positions_m)
    np.testing.assert_array_equal(watched.final_positions_m, alone.final_positions_m)
    np.testing.assert_array_equal(watched.normalized_cost, alone.normalized_cost)


def test_drone_shapes_are_the_mjcf_visual_geoms() -> None:
    shapes = {s.name: s for s in drone_shapes()}
    assert "hull" not in shapes  # the collision box is not drawn
    assert {"plate", "arm_0", "prop_0", "leg_l", "skid_r"} <= set(shapes)
    assert len(shapes) == 13
    assert shapes["plate"].kind == "box" and shapes["plate"].size == pytest.approx((0.07, 0.07,
                                                                                    0.025))
    arm = shapes["arm_0"]  # fromto 0 0 0.03 -> 0.174 -0.174 0.03: compiled to centre + half length
    assert arm.kind == "capsule"
    assert arm.pos_m == pytest.approx((0.087, -0.087, 0.03))
    assert arm.size[1] == pytest.approx(np.hypot(0.174, 0.174) / 2)
    axis = arm.transform()[:3, 2]  # the capsule's z axis lies along the arm
    assert abs(axis @ np.array([1, -1, 0]) / np.sqrt(2)) == pytest.approx(1.0)
    assert shapes["prop_0"].rgba[0] == pytest.approx(0.8)


def test_rasterized_runs_equal_the_dense_mask() -> None:
    _, field, _ = small_run()
    sensed = SensedMaps(field, 3)
    rng = np.random.default_rng(0)
    sensed.sense_square(rng.uniform(0, 250, (3, 2)), 64.0)
    sensed.sense_square(rng.uniform(0, 250, (3, 2)), 40.0)  # several runs per column
    union = sensed.union
    got = overlays.rasterize_runs(union.runs[0], union.counts[0], field.shape[1])
    np.testing.assert_array_equal(got, union.dense(0))


def test_sensed_overlay_credits_the_nearest_robot_and_reports_changed_tiles() -> None:
    _, field, _ = small_run()
    p = np.array([[40.0, 40.0], [200.0, 60.0], [120.0, 200.0]])
    sensed = SensedMaps(field, 3)
    sensed.sense_square(p, 64.0)
    overlay = overlays.SensedOverlay(field.shape, field.resolution_m, 3, max_px=1024, tile_px=64)
    tiles = overlay.update(sensed.union.runs[0], sensed.union.counts[0], p, np.ones(3, bool))
    dense = sensed.union.dense(0)
    np.testing.assert_array_equal(overlay.owner >= 0, dense)
    cells = np.argwhere(dense)
    nearest = np.argmin(((cells[:, None, :] + 0.5 - p[None]) ** 2).sum(axis=2), axis=1)
    np.testing.assert_array_equal(overlay.owner[dense], nearest)
    assert set(tiles) == {tuple(t) for t in np.unique(cells // 64, axis=0)}
    # nothing new: no tile changes; new cells only touch their own tiles
    assert overlay.update(sensed.union.runs[0], sensed.union.counts[0], p, np.ones(3, bool)) == []
    sensed.sense_square(np.array([[240.0, 240.0]]).repeat(3, 0), 8.0)
    again = overlay.update(sensed.union.runs[0], sensed.union.counts[0], p, np.ones(3, bool))
    assert again == [(3, 3)]
    image = overlay.tile_image(0, 0)
    assert image.shape == (64, 64, 4)  # row 0 at the top (largest y): cell (10, 10) is row 53
    assert image[63 - 10, 10, 3] > 0 and image[0, 0, 3] == 0 and image[63, 0, 3] == 0


def test_voronoi_segments_are_equidistant_boundaries() -> None:
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 100, (12, 2))
    seg = overlays.voronoi_segments(p, (100.0, 100.0), 0.5)
    assert len(seg) >= 12 and np.allclose(seg[:, :, 2], 0.5)
    for t in (0.0, 0.5, 1.0):  # every point of a boundary is equidistant to its two nearest
        q = seg[:, 0, :2] * (1 - t) + seg[:, 1, :2] * t
        d = np.sort(np.linalg.norm(q[:, None, :] - p[None], axis=2), axis=1)
        np.testing.assert_allclose(d[:, 0], d[:, 1], atol=1e-3)
    assert (seg[:, :, :2] >= -1e-6).all() and (seg[:, :, :2] <= 100 + 1e-6).all()
    assert len(overlays.voronoi_segments(p[:1], (100.0, 100.0), 0.0)) == 0


def test_a_level_cameras_footprint_is_the_square() -> None:
    from lpac_physics.physics.camera import CameraParams

    p = np.array([[50.0, 60.0, 20.0], [10.0, 10.0, 20.0]])
    level = np.tile([1.0, 0, 0, 0], (2, 1))
    cam = overlays.camera_footprint_segments(p, level, CameraParams.for_footprint(64, 20), 0.0)
    square = overlays.square_footprint_segments(p, 64.0, 0.0)
    key = lambda s: sorted(map(tuple, np.round(s.reshape(-1, 3), 3)))  # noqa: E731
    assert len(cam) == 8 and key(cam) == key(square)
    tilted = np.tile([np.cos(0.2), np.sin(0.2), 0, 0], (2, 1))  # rolled 0.4 rad
    on_gimbal = CameraParams.for_footprint(64, 20, mount="gimbal")
    on_body = CameraParams.for_footprint(64, 20, mount="body")
    drawn = overlays.camera_footprint_segments(p, tilted, on_gimbal, 0.0)
    assert key(drawn) == key(square)  # a gimbal keeps the footprint square under a tilt
    assert key(overlays.camera_footprint_segments(p, tilted, on_body, 0.0)) != key(square)


def test_observer_records_a_replay_per_controller(tmp_path: Path) -> None:
    from lpac_physics.viz.observer import VizObserver
    from lpac_physics.viz.replay import ReplayRecorder, replay_path

    scenario, field, starts = small_run(steps=30)
    recorder = ReplayRecorder(tmp_path / "run.html", max_keyframes=11)
    with VizObserver([recorder]) as observer:
        run_with(observer, scenario, field, starts)
    assert recorder.written == [tmp_path / "run.html"]
    html = (tmp_path / "run.html").read_text()
    block = html.split('<script id="lpac-commands" type="application/json">')[1]
    commands = [umsgpack.unpackb(base64.b64decode(c))
                for c in json.loads(block.split("</script>")[0])]  # fmt: skip
    kinds = [c["type"] for c in commands]
    assert kinds[0] == "delete" and kinds[-1] == "set_animation" and "set_object" in kinds
    paths = {c["path"] for c in commands if c["type"] == "set_object"}
    assert {"/meshcat/ground", "/meshcat/voronoi/s0", "/meshcat/voronoi/s30"} <= paths
    drone_7 = {p for p in paths if p.startswith("/meshcat/drones/d7/body/")}
    assert drone_7 == {f"/meshcat/drones/d7/body/m{k}" for k in range(3)}  # one per material
    # no address to fetch (the XHTML namespace is a name, not a fetch; the browser test
    # checks that loading the page requests nothing)
    for scheme in ("http://", "https://", "src=\"//"):
        assert html.replace("http://www.w3.org/1999/xhtml", "").count(scheme) == 0
    names = ("clairvoyant", "lpac:/tmp/my policy.pt")
    assert replay_path(Path("a/r.html"), names[1], names) == Path("a/r-lpac_tmp_my_policy.pt.html")
    assert replay_path(Path("a/r.html"), "x", ("x",)) == Path("a/r.html")
    with pytest.raises(ValueError, match="html"):
        ReplayRecorder(tmp_path / "run.txt")


def test_recorded_frames_keep_step_order_and_visibility() -> None:
    from lpac_physics.viz.frames import FrameBuilder
    from lpac_physics.viz.observer import VizObserver
    from lpac_physics.viz.replay import ReplayRecorder

    class Keep(ReplayRecorder):
        def __init__(self) -> None:
            super().__init__("unused.html", max_keyframes=5)
            self.steps: list[int] = []
            self.trail_lengths: list[int] = []

        def frame(self, update, snap, builder: FrameBuilder) -> None:
            self.steps.append(update.step)
            self.trail_lengths.append(len(update.trail.segments))
            super().frame(update, snap, builder)

        def end(self, result: ControllerResult) -> None:
            self.animation = self._animation(50.0).lower()

    scenario, field, starts = small_run(steps=20)
    keep = Keep()
    with VizObserver([keep]) as observer:
        run_with(observer, scenario, field, starts)
    assert keep.steps == [0, 5, 10, 15, 20]
    n = 8
    assert keep.trail_lengths == [0] + [5 * n] * 4  # every step's segment, once
    clips = {a["path"]: a["clip"] for a in keep.animation["animations"]}
    pose = clips["/meshcat/drones/d0"]["tracks"]
    assert [k["time"] for k in pose[0]["keys"]] == keep.steps
    vis = clips["/meshcat/voronoi/s5"]["tracks"][0]
    assert [(k["time"], k["value"]) for k in vis["keys"]] == [(0, False), (5, True), (10, False)]
    assert [(k["time"], k["value"]) for k in clips["/meshcat/voronoi/s20"]["tracks"][0]["keys"]] \
        == [(0, False), (20, True)]


def test_viewer_draws_mujoco_poses() -> None:
    from lpac_physics.viz.frames import FrameBuilder, ViewRun, ViewStyle
    from lpac_physics.viz.observer import VizObserver

    class Last:
        live = False
        style = ViewStyle()

        def wants(self, step: int, steps: int, now_s: float) -> bool:
            return step == steps

        def begin(self, run: ViewRun, builder: FrameBuilder) -> None:
            self.run = run

        def frame(self, update, snap, builder) -> None:
            self.update = update

        def end(self, result: ControllerResult) -> None:
            self.result = result

    class KeepBackend(VizObserver):
        def on_start(self, run: RunStart) -> None:
            self.backend = run.backend
            super().on_start(run)

    scenario, field, starts = small_run(steps=3, backend="mujoco")
    last = Last()
    with KeepBackend([last]) as observer:
        run_with(observer, scenario, field, starts)
    poses = last.update.drone_poses
    np.testing.assert_allclose(poses[:, :3, 3], observer.backend.positions_3d_m)
    assert (poses[:, 2, 3] > 15).all()  # at cruise altitude, not the kinematic drawing height
    assert len(last.update.footprints.segments) >= 3 * 8
    assert last.run.num_robots == 8 and len(last.result.normalized_cost) == 4


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_the_observers_history_is_the_plain_drawn_positions(backend: str) -> None:
    """The observer's per-step fast path (the backend's kind decided once per run, positions
    written into the history's row) stores what ``drawn_positions`` gives, at every step, on a
    backend with poses and on one without; it times itself and the loop."""
    from lpac_physics.viz.frames import FrameBuilder, ViewRun, ViewStyle
    from lpac_physics.viz.observer import VizObserver, drawn_positions

    class Never:
        live = False
        style = ViewStyle()

        def wants(self, step: int, steps: int, now_s: float) -> bool:
            return False

        def begin(self, run: ViewRun, builder: FrameBuilder) -> None: ...

        def frame(self, update, snap, builder) -> None: ...

        def end(self, result: ControllerResult) -> None: ...

    plain: list[np.ndarray] = []

    class AlsoPlain(VizObserver):
        def on_step(self, state: StepState) -> None:
            super().on_step(state)
            plain.append(drawn_positions(state, 20.0))

    scenario, field, starts = small_run(steps=6, backend=backend)
    with AlsoPlain([Never()], altitude_m=20.0) as observer:
        run_with(observer, scenario, field, starts)
    assert len(plain) == 7
    np.testing.assert_array_equal(observer._history, np.stack(plain))
    if backend == "kinematic":
        assert (observer._history[:, :, 2] == 20.0).all()
    else:  # flying: the poses, not the drawing altitude
        assert not np.isclose(observer._history[-1, :, 2], 20.0).any()
    assert 0 < observer.step_s < observer.loop_s
    assert observer.step_fraction == observer.step_s / observer.loop_s


@pytest.mark.parametrize("backend", ["kinematic", "mujoco"])
def test_the_start_frame_is_the_drones_where_they_start_with_nothing_sensed(backend: str) -> None:
    """A live sink is given, before the loop, the run's start: the drones at their initial
    positions (MuJoCo: on the ground, before takeoff; points: at the drawing altitude), nothing
    sensed and no links; its frame has no sensed tiles, links or trajectory, and a footprint
    per drone."""
    from lpac_physics.viz.frames import FrameBuilder, ViewStyle
    from lpac_physics.viz.observer import VizObserver

    class KeepStart:
        live, error = True, None

        def begin(self, run, start) -> None:
            self.run, self.start = run, start

        def ready(self, step: int, steps: int, now_s: float) -> bool:
            return False

        def frame(self, snap) -> None: ...

        def end(self, result) -> None: ...

        def close(self, wait_s: float = 0.0) -> None: ...

    scenario, field, starts = small_run(steps=3, backend=backend)
    sink = KeepStart()
    with VizObserver([sink], altitude_m=20.0) as observer:
        run_with(observer, scenario, field, starts)
    start = sink.start
    assert start.step == 0 and start.time_s == 0.0 and start.active.all()
    np.testing.assert_allclose(start.positions_m[:, :2], starts)
    if backend == "kinematic":
        assert (start.positions_m[:, 2] == 20.0).all()
        np.testing.assert_array_equal(start.quats_wxyz, np.tile([1.0, 0, 0, 0], (8, 1)))
    else:  # on the ground, before takeoff
        assert (start.positions_m[:, 2] < 1.0).all()
        np.testing.assert_allclose(np.linalg.norm(start.quats_wxyz, axis=1), 1.0)
    assert start.union_counts.sum() == 0 and len(start.edges) == 0
    np.testing.assert_array_equal(start.history, start.positions_m[None])
    update = FrameBuilder(sink.run, ViewStyle()).update(start)
    assert update.tiles == () and len(update.links.segments) == 0
    assert len(update.trail.segments) == 0 and len(update.footprints.segments) >= 4 * 8
    np.testing.assert_allclose(update.drone_poses[:, :3, 3], start.positions_m)


def test_a_failing_sink_stops_drawing_and_is_reported() -> None:
    from lpac_physics.viz.observer import VizObserver
    from lpac_physics.viz.replay import ReplayRecorder

    class Broken(ReplayRecorder):
        def frame(self, update, snap, builder) -> None:
            raise OSError("disk full")

    scenario, field, starts = small_run(steps=5)
    observer = VizObserver([Broken("x.html")])
    result = run_with(observer, scenario, field, starts)  # the run itself finishes
    assert len(result.normalized_cost) == 6
    with pytest.raises(RuntimeError, match="viewer failed: disk full"):
        observer.close()


def listening_addresses(pid: int) -> list[str]:
    """Local addresses of the TCP sockets process ``pid`` listens on (from /proc)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().as_posix()
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table, width in (("tcp", 8), ("tcp6", 32)):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[3] == "0A" and cols[9] in inodes:  # 0A: LISTEN
                addr = cols[1].split(":")[0]
                raw = bytes.fromhex(addr)
                if width == 8:
                    out.append(socket.inet_ntop(socket.AF_INET, raw[::-1]))
                else:
                    words = b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4))
                    out.append(socket.inet_ntop(socket.AF_INET6, words))
    return out


def test_server_listens_on_loopback_only() -> None:
    from lpac_physics.viz.meshcat_viewer import MeshcatClient, MeshcatServer

    with MeshcatServer() as server:
        assert server.web_url.startswith("http://127.0.0.1:")
        assert server.zmq_url.startswith("tcp://127.0.0.1:")
        addresses = listening_addresses(server.pid)
        assert len(addresses) == 2 and set(addresses) == {"127.0.0.1"}
        client = MeshcatClient(server.zmq_url)
        assert "MeshCat" in client.scene_html()
        client.close()
    assert server.pid is None


def test_sync_without_a_page_answers_at_once_and_the_client_goes_on() -> None:
    from meshcat import commands as mc

    from lpac_physics.viz.meshcat_scene import path
    from lpac_physics.viz.meshcat_server import SYNC_TIMEOUT_S
    from lpac_physics.viz.meshcat_viewer import MeshcatClient, MeshcatServer

    with MeshcatServer() as server:
        client = MeshcatClient(server.zmq_url)
        start = time.monotonic()
        assert client.sync() == (0, 0)  # pages, of which render on the CPU
        assert time.monotonic() - start < SYNC_TIMEOUT_S  # it did not wait for a page
        client.send([mc.SetProperty("visible", False, path("drones"))])
        assert client.sync() == (0, 0)
        client.close()


def test_a_malformed_request_is_answered_and_the_server_goes_on() -> None:
    """A first frame or a batch path that is not UTF-8, an empty request: each gets an error
    reply, and the next request is served (a REP socket left unanswered reads nothing more)."""
    import zmq

    from lpac_physics.viz.meshcat_viewer import MeshcatClient, MeshcatServer

    with MeshcatServer() as server:
        raw = zmq.Context.instance().socket(zmq.REQ)
        raw.setsockopt(zmq.RCVTIMEO, 10_000)
        raw.setsockopt(zmq.LINGER, 0)
        raw.connect(server.zmq_url)
        for request in ([b"\xff\xfe"], [b"\xff", b"/a", b"x"], [b"batch", b"",
                        b"set_transform", b"/\xff", b"x"]):  # fmt: skip
            raw.send_multipart(request)
            assert raw.recv().startswith(b"error"), request
        raw.close()
        client = MeshcatClient(server.zmq_url)
        assert client.sync() == (0, 0)
        assert "MeshCat" in client.scene_html()
        client.close()


def test_a_batch_builds_the_same_scene_as_one_request_per_command() -> None:
    """The server's ``batch`` (what ``MeshcatClient.send`` sends) applies its commands as
    meshcat's one-request-per-command protocol does: the same scene tree, which is what a page
    that connects later is sent. A malformed batch is refused and the server goes on."""
    import zmq
    from meshcat import commands as mc

    from lpac_physics.viz.frames import FrameBuilder, ViewStyle
    from lpac_physics.viz.meshcat_scene import command_frames, frame_commands, path, setup_commands
    from lpac_physics.viz.meshcat_server import BATCH
    from lpac_physics.viz.meshcat_viewer import MeshcatClient, MeshcatServer

    scenario, field, starts = small_run(steps=4)
    keep = KeptSnapshots()
    run_with(keep, scenario, field, starts)
    snaps = keep.snaps
    builder = FrameBuilder(keep.view, ViewStyle())
    commands = setup_commands(builder.setup)
    for k, snap in enumerate(snaps):
        commands += frame_commands(builder.update(snap), f"p{k}")
    commands += [mc.Delete(path("trajectories", "p1")),
                 mc.SetProperty("visible", False, path("voronoi")),
                 next(c for c in commands if c.lower()["path"] == "/meshcat/ground")]  # fmt: skip
    frames = [command_frames(command) for command in commands]
    assert {f[0] for f in frames} >= {b"delete", b"set_object", b"set_transform",
                                      b"set_property"}  # fmt: skip

    scenes = []
    for batched in (False, True):
        with MeshcatServer() as server:
            socket = zmq.Context.instance().socket(zmq.REQ)
            socket.connect(server.zmq_url)
            if batched:
                socket.send_multipart([BATCH, b""] + [part for f in frames for part in f])
                assert socket.recv() == b"ok"
            else:
                for f in frames:
                    socket.send_multipart(f)
                    assert socket.recv() == b"ok"
            socket.close(linger=0)
            client = MeshcatClient(server.zmq_url)
            scenes.append(client.scene_html())
            if batched:
                for bad in ([BATCH, b"", b"set_object", b"/meshcat/x"],
                            [BATCH, b"", b"explode", b"/meshcat/x", b"data"]):  # fmt: skip
                    client._socket.send_multipart(bad)
                    assert client._socket.recv().startswith(b"error: a batch is")
                client.send([mc.SetProperty("visible", True, path("voronoi"))])  # goes on
                assert client.scene_html() != scenes[-1]
            client.close()
    assert len(scenes[0]) > 10_000 and scenes[0] == scenes[1]


def test_trail_objects_merge_log_structured() -> None:
    """Applied in order, the deletions and creations leave the page objects that cover the
    steps so far exactly once, at most fanout - 1 per level; a piece merged at once is never
    created."""
    from lpac_physics.viz.meshcat_viewer import TrailObjects

    trail = TrailObjects(fanout=3)
    page: dict[str, tuple[int, int]] = {}
    created_total = 0
    for k in range(40):
        deleted, created = trail.add(5 * k, 5 * (k + 1))
        for name in deleted:
            del page[name]  # only what the page has is deleted
        for name, start, stop in created:
            assert name not in page
            page[name] = (start, stop)
        created_total += len(created)
        spans = sorted(page.values())
        assert spans[0][0] == 0 and spans[-1][1] == 5 * (k + 1)
        assert all(a[1] == b[0] for a, b in itertools.pairwise(spans))  # no gap or overlap
        assert len(page) <= 2 * len(trail.levels)
    assert len(page) == 4  # 40 = 1*27 + 1*9 + 1*3 + 1 in base 3
    assert created_total < 40 + 40  # each step re-sent once per level, not with every merge
    with pytest.raises(ValueError, match="fanout"):
        TrailObjects(fanout=1)


class KeptSnapshots(Recording):
    """Keeps the run's ``ViewRun``, its drawn history (kinematic robots at 20 m) and the
    snapshots of the steps ``keep`` picks, as the live view would take them."""

    def __init__(self, keep: Callable[[int], bool] = lambda step: True) -> None:
        super().__init__()
        self.keep = keep
        self.snaps: list = []

    def on_start(self, run: RunStart) -> None:
        from lpac_physics.viz.frames import ViewRun

        self.view = ViewRun.of(run)
        self.history = np.zeros((run.steps + 1, run.backend.num_robots, 3))

    def on_step(self, state: StepState) -> None:
        from lpac_physics.viz.observer import capture, drawn_positions

        p = drawn_positions(state, 20.0)
        self.history[state.step] = p
        if self.keep(state.step):
            self.snaps.append(capture(state, p, self.history))


class KeptCommands:
    """A ``MeshcatClient`` stand-in that keeps the (lowered) commands sent to it."""

    def __init__(self) -> None:
        self.sent: list[dict] = []

    def send(self, commands: list) -> None:
        self.sent += [c.lower() for c in commands]

    def sync(self) -> tuple[int, int]:  # a PagesDrawn
        from lpac_physics.viz.meshcat_viewer import PagesDrawn

        return PagesDrawn(0, 0)


def drawn_with(command: dict) -> list[str]:
    """The materials (with their textures' settings) a lowered ``set_object`` draws with, as
    JSON without the uuids and images that differ between objects."""
    obj = command["object"]
    textures = {t["uuid"]: {k: v for k, v in t.items() if k not in ("uuid", "image")}
                for t in obj.get("textures", [])}  # fmt: skip
    out = []
    for material in obj["materials"]:
        kept = {k: v for k, v in material.items() if k not in ("uuid", "map")}
        if "map" in material:
            kept["map"] = textures[material["map"]]
        out.append(json.dumps(kept, sort_keys=True))
    return out


def test_the_live_scene_draws_every_material_its_frames_bring() -> None:
    """What ``MeshcatSink.begin`` sends (the scene, then the start frame) already draws with
    every material a later frame brings (sensed tiles, coloured trajectories), so a page on the
    CPU compiles them before the loop; the specks that do so (``warm_up_commands``) are
    smaller than a centimetre."""
    from lpac_physics.viz.frames import FrameBuilder, ViewStyle
    from lpac_physics.viz.meshcat_viewer import MeshcatSink

    scenario, field, starts = small_run(steps=12)
    keep = KeptSnapshots(lambda step: step in (0, 12))
    run_with(keep, scenario, field, starts)
    client = KeptCommands()
    sink = MeshcatSink(client, ViewStyle())
    builder = FrameBuilder(keep.view, sink.style)
    sink.begin(keep.view, builder)
    scene = len(client.sent)
    start, later = keep.snaps
    start = replace(start, union_runs=start.union_runs[:, :0], union_counts=0 * start.union_counts)
    sink.frame(builder.update(start), start, builder)  # nothing sensed yet: no tiles
    before_loop = len(client.sent)
    sink.frame(builder.update(later), later, builder)
    early = {m for c in client.sent[:before_loop] if c["type"] == "set_object"
             for m in drawn_with(c)}  # fmt: skip
    brought = {m for c in client.sent[before_loop:] if c["type"] == "set_object"
               for m in drawn_with(c)}  # fmt: skip
    paths = {c["path"] for c in client.sent[before_loop:]}
    assert any(p.startswith("/meshcat/sensed/") for p in paths)
    assert any(p.startswith("/meshcat/trajectories/") for p in paths)
    assert brought <= early
    specks = [c for c in client.sent[:scene] if c["path"].startswith("/meshcat/warmup/")]
    assert len(specks) == 2
    for c in specks:
        geometry = c["object"]["geometries"][0]
        if "width" in geometry:  # the tile's plane
            assert max(geometry["width"], geometry["height"]) < 0.01
        else:
            raw = geometry["data"]["attributes"]["position"]["array"]
            points = np.frombuffer(raw.data, np.float32).reshape(-1, 3)
            assert np.ptp(points, axis=0).max() < 0.01


def test_the_live_sinks_trajectory_objects_are_the_whole_path() -> None:
    """``MeshcatSink`` over a run's frames (to a client that keeps the commands): the page's
    trajectory objects, once the commands are applied, hold each robot's path from step 0 to
    the last frame, each step's segment once."""
    from lpac_physics.viz.frames import FrameBuilder, ViewStyle
    from lpac_physics.viz.meshcat_viewer import MeshcatSink

    scenario, field, starts = small_run(steps=60)
    keep = KeptSnapshots(lambda step: step % 2 == 0)
    run_with(keep, scenario, field, starts)
    client = KeptCommands()
    sink = MeshcatSink(client, ViewStyle())
    builder = FrameBuilder(keep.view, sink.style)
    sink.begin(keep.view, builder)
    for snap in keep.snaps:
        sink.frame(builder.update(snap), snap, builder)
    page: dict[str, np.ndarray] = {}
    for c in client.sent:
        if c["path"].startswith("/meshcat/trajectories/"):
            if c["type"] == "delete":
                del page[c["path"]]
            else:
                raw = c["object"]["geometries"][0]["data"]["attributes"]["position"]["array"]
                page[c["path"]] = np.frombuffer(raw.data, np.float32).reshape(-1, 2, 3)
    drawn = np.concatenate(list(page.values()))
    expected = builder.trail_between(keep.history, 0, 60).segments
    key = lambda s: sorted(map(tuple, np.round(s.reshape(len(s), -1), 4)))  # noqa: E731
    assert len(drawn) == len(expected) == 60 * 8 and key(drawn) == key(expected)
    assert len(page) < len(keep.snaps) // 2  # merged
