"""Ctrl-C on a real process: `run`, `eval`, `generate` and `train` exit with 130 and one line,
and what they wrote before it is intact (and resumed where the command resumes).

Each command runs in its own session and gets SIGINT on its whole process group, as a terminal's
Ctrl-C does (worker processes included), once its first output file exists."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from lpac_physics.cli import main

SCENARIO = """\
name = "interrupt"
[world]
size_m = 256.0
num_features = 8
[robots]
count = 8
[sensor]
fov_m = 32.0
[comm]
range_m = 96.0
[control]
local_window_m = 128.0
"""
INTERRUPTED = "lpac-physics: interrupted\n"


def command() -> list[str]:
    script = Path(sys.executable).parent / "lpac-physics"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "lpac_physics"]


def interrupt_when(
    args: list[str], ready: Callable[[], bool], program: list[str] | None = None,
    settle_s: float = 0.0,
) -> subprocess.CompletedProcess:  # fmt: skip
    """Runs ``PROGRAM ARGS`` (default ``lpac-physics``), sends Ctrl-C ``settle_s`` after
    ``ready()``, returns how it ended."""
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [*(program or command()), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, start_new_session=True, env=env,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 180
        while not ready():
            if proc.poll() is not None or time.monotonic() > deadline:
                out, err = proc.communicate(timeout=5) if proc.poll() is not None else ("", "")
                pytest.fail(f"ended (rc {proc.returncode}) before it could be interrupted: {err}")
            time.sleep(0.02)
        time.sleep(settle_s)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    ended = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    ended.pid = proc.pid  # the process group's id
    return ended


def assert_interrupted(ended: subprocess.CompletedProcess) -> None:
    assert ended.returncode == 130, ended.stderr
    assert ended.stderr == INTERRUPTED  # one line: no traceback, also none from workers


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("scenario") / "interrupt.toml"
    path.write_text(SCENARIO, encoding="utf-8")
    return path


def test_run_keeps_the_controllers_that_finished(scenario: Path, tmp_path: Path) -> None:
    """Ctrl-C during the second controller: the first one's run and the steps the second had
    done are written (complete = false)."""
    out = tmp_path / "run"
    steps = 3000  # ~2 s per controller here: Ctrl-C lands while the second or third runs
    ended = interrupt_when(  # cost.png is the first controller's last output: the second starts
        ["run", str(scenario), "--steps", str(steps), "--out", str(out), "--quiet"],
        lambda: (out / "cost.png").exists(), settle_s=0.5,
    )
    assert_interrupted(ended)
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["complete"] is False
    done = list(summary["controllers"])
    assert 2 <= len(done) <= 3 and done[0] == "clairvoyant"
    *finished, stopped = summary["controllers"].values()
    for c in finished:
        assert len(c["normalized_cost"]) == steps + 1 and not c["interrupted"]
    assert stopped["interrupted"] and 1 <= len(stopped["normalized_cost"]) < steps + 1
    header, *rows = (out / "cost.csv").read_text(encoding="utf-8").splitlines()
    assert header == "step," + ",".join(done) and len(rows) == steps + 1
    assert rows[-1].endswith(",")  # the stopped controller's missing steps are empty
    assert (out / "cost.png").read_bytes()[:4] == b"\x89PNG"
    assert (out / "scenario.toml").is_file()


def test_run_with_the_viewer_ends_cleanly_and_leaves_no_process(
    scenario: Path, tmp_path: Path
) -> None:
    """Ctrl-C in ``run --viewer meshcat --record``: one line, the finished controller's replay
    kept, and nothing left of the run's process group (the Meshcat server, the drawing
    process) once it has exited."""
    pytest.importorskip("meshcat")
    out, replay = tmp_path / "run", tmp_path / "replay.html"
    ended = interrupt_when(
        ["run", str(scenario), "--steps", "1500", "--out", str(out), "--quiet",
         "--viewer", "meshcat", "--record", str(replay)],
        lambda: (out / "summary.json").exists(),
    )  # fmt: skip
    assert_interrupted(ended)
    assert (tmp_path / "replay-clairvoyant.html").stat().st_size > 10_000
    deadline = time.monotonic() + 10
    while True:
        try:
            os.killpg(ended.pid, 0)  # anyone left in the group
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "processes of the run were left running"
        time.sleep(0.1)


def test_eval_with_workers_keeps_finished_worlds_and_resumes(
    scenario: Path, tmp_path: Path
) -> None:
    out = tmp_path / "eval"
    args = ["eval", str(scenario), "--worlds", "4", "--steps", "300", "--out", str(out)]
    worlds = out / "worlds"
    ended = interrupt_when(
        [*args, "--workers", "2", "--quiet"], lambda: any(worlds.glob("world-*.json"))
    )
    assert_interrupted(ended)
    kept = {p.name: p.stat().st_mtime_ns for p in worlds.glob("world-*.json")}
    assert 1 <= len(kept) < 4
    for name in kept:
        assert len(json.loads((worlds / name).read_text())["controllers"]) == 3
    assert not (out / "eval.json").exists()
    # the rerun computes only the missing worlds
    assert main([*args, "--workers", "1", "--quiet"]) == 0
    after = {p.name: p.stat().st_mtime_ns for p in worlds.glob("world-*.json")}
    assert len(after) == 4
    assert all(after[name] == mtime for name, mtime in kept.items())
    assert json.loads((out / "eval.json").read_text())["worlds"] == 4


def test_generate_keeps_whole_chunks(scenario: Path, tmp_path: Path) -> None:
    out = tmp_path / "data"
    ended = interrupt_when(
        ["generate", str(scenario), "--worlds", "30", "--out", str(out), "--workers", "1",
         "--quiet"],
        lambda: any(out.glob("world-*.npz")),
    )  # fmt: skip
    assert_interrupted(ended)
    chunks = sorted(out.glob("world-*.npz"))
    assert 1 <= len(chunks) < 30
    for chunk in chunks:
        with np.load(chunk) as arrays:
            assert len(arrays["steps"]) > 0
    assert (out / "manifest.json").is_file()


def test_train_checkpoints_on_ctrl_c(scenario: Path, tmp_path: Path) -> None:
    data, out = tmp_path / "data", tmp_path / "train"
    short = tmp_path / "short.toml"  # 100 steps: a small dataset, quick epochs
    short.write_text(scenario.read_text(encoding="utf-8") + "[run]\nsteps = 100\n")
    assert main(["generate", str(short), "--worlds", "3", "--out", str(data), "--workers", "1",
                 "--quiet"]) == 0  # fmt: skip
    ended = interrupt_when(
        ["train", str(data), "--out", str(out), "--epochs", "1000", "--threads", "1", "--quiet"],
        lambda: (out / "checkpoint.pt").exists(),
    )
    assert_interrupted(ended)
    state = torch.load(out / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert state["format"] == "lpac-physics/train-checkpoint"
    assert (state["epoch"], state["batch_in_epoch"]) >= (1, 0)


def test_ctrl_c_while_run_outputs_are_written_waits_for_all_of_them(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SIGINT in the middle of write_run (here: while the plot is drawn) is raised only after
    summary.json, cost.csv, cost.png and scenario.toml are all written."""
    from lpac_physics.config import Scenario
    from lpac_physics.sim import outputs
    from lpac_physics.sim.experiment import run_scenario
    from lpac_physics.viz import figures

    scenario = Scenario().replace(**{"world.size_m": 64.0, "robots.count": 3, "run.steps": 2,
                                     "run.controllers": ("clairvoyant",)})  # fmt: skip
    results = run_scenario(scenario)
    plot = figures.plot_curves

    def plot_then_interrupt(*args: object, **kwargs: object) -> None:
        os.kill(os.getpid(), signal.SIGINT)
        plot(*args, **kwargs)

    monkeypatch.setattr(figures, "plot_curves", plot_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        outputs.write_run(tmp_path, scenario, results, figures.plot_run)
    for name in ("scenario.toml", "summary.json", "cost.csv", "cost.png"):
        assert (tmp_path / name).is_file(), name
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_ctrl_c_inside_a_numba_kernel_ends_as_an_interrupt(monkeypatch, capsys) -> None:
    """A SIGINT that lands in a Numba kernel surfaces as a SystemError ("returned a result with
    an exception set") caused by the KeyboardInterrupt; it must end like any other Ctrl-C."""
    import threading

    from lpac_physics import cli
    from lpac_physics.comm.graph import disk_graph

    p = np.random.default_rng(0).uniform(0, 1024, (32, 2))
    disk_graph(p, 128.0)  # compiled before the clock starts

    def graphs_until_interrupted(args) -> int:
        threading.Timer(0.05, lambda: os.kill(os.getpid(), signal.SIGINT)).start()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            disk_graph(p, 128.0)  # nearly all the time is spent in the kernel
        return 0

    monkeypatch.setattr(cli, "cmd_schema", graphs_until_interrupted)
    assert main(["schema"]) == 130
    assert capsys.readouterr().err == INTERRUPTED


def test_a_system_error_not_caused_by_ctrl_c_is_not_hidden(monkeypatch) -> None:
    from lpac_physics import cli

    def broken(args) -> int:
        raise SystemError("a real bug")

    monkeypatch.setattr(cli, "cmd_schema", broken)
    with pytest.raises(SystemError, match="a real bug"):
        main(["schema"])


def test_ctrl_c_inside_an_extension_module_import_ends_as_an_interrupt(monkeypatch, capsys):
    """A SIGINT during ``import mujoco`` surfaced as ImportError("initialization failed")
    caused by the KeyboardInterrupt, with a traceback and exit status 1."""
    from lpac_physics import cli

    def interrupted_import(args) -> int:
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as err:
            raise ImportError("initialization failed") from err

    monkeypatch.setattr(cli, "cmd_schema", interrupted_import)
    assert main(["schema"]) == 130
    assert capsys.readouterr().err == INTERRUPTED


MODULE_THAT_GETS_CTRL_C = """\
import os, signal, time
for _ in range({times}):
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.12)  # past a resend of the SIGINT held back
FINISHED = True
"""


def module_that_gets_ctrl_c(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, name: str,
                            times: int = 1) -> None:  # fmt: skip
    """``name``, importable (and not yet imported), sends itself ``times`` SIGINTs."""
    (tmp_path / f"{name}.py").write_text(MODULE_THAT_GETS_CTRL_C.format(times=times))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)


@pytest.mark.parametrize("times", [1, 3])
def test_ctrl_c_during_an_import_comes_once_the_import_is_done(tmp_path, monkeypatch,
                                                               times) -> None:  # fmt: skip
    """SIGINTs while a module's code runs do not break the import (nor land in the import
    machinery, where Python can drop them): the import finishes and one KeyboardInterrupt
    comes right after."""
    from lpac_physics.interrupts import RESEND_S, interrupts_outside_imports

    module_that_gets_ctrl_c(tmp_path, monkeypatch, "gets_ctrl_c", times)
    imported, waited = [], []
    with pytest.raises(KeyboardInterrupt), interrupts_outside_imports():
        import gets_ctrl_c

        imported.append(gets_ctrl_c.FINISHED)
        for _ in range(int(10.0 / RESEND_S)):  # far longer than it takes
            time.sleep(RESEND_S)
            waited.append(RESEND_S)
    assert imported == [True] and sum(waited) < 5.0
    time.sleep(5 * RESEND_S)  # no second one follows (it would fail this test)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_ctrl_c_held_during_an_import_ends_the_command(tmp_path, monkeypatch, capsys) -> None:
    """A command with no loop step after the import still ends as interrupted."""
    from lpac_physics import cli

    module_that_gets_ctrl_c(tmp_path, monkeypatch, "gets_ctrl_c_too")

    def imports(args) -> int:
        import gets_ctrl_c_too  # noqa: F401

        return 0

    monkeypatch.setattr(cli, "cmd_schema", imports)
    assert main(["schema"]) == 130
    assert capsys.readouterr().err == INTERRUPTED
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_an_ignored_ctrl_c_stays_ignored(tmp_path, monkeypatch) -> None:
    """A command started with SIGINT ignored (a shell script's background job) ignores it."""
    from lpac_physics.interrupts import interrupts_outside_imports

    module_that_gets_ctrl_c(tmp_path, monkeypatch, "ignores_ctrl_c")
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a background job inherits it
    try:
        with interrupts_outside_imports():
            os.kill(os.getpid(), signal.SIGINT)
            import ignores_ctrl_c

            time.sleep(0.2)
        assert ignores_ctrl_c.FINISHED
    finally:
        signal.signal(signal.SIGINT, previous)


def test_ctrl_c_outside_an_import_is_raised_at_once() -> None:
    from lpac_physics.interrupts import interrupts_outside_imports

    done = []
    with pytest.raises(KeyboardInterrupt), interrupts_outside_imports():
        os.kill(os.getpid(), signal.SIGINT)
        done.append("after the signal")
    assert done == []


def test_errors_not_caused_by_ctrl_c_are_reported_as_before(monkeypatch, capsys) -> None:
    from lpac_physics import cli

    def missing(args) -> int:
        raise ImportError("no module named nowhere")

    monkeypatch.setattr(cli, "cmd_schema", missing)
    with pytest.raises(ImportError, match="nowhere"):
        main(["schema"])

    def bad_value(args) -> int:
        raise ValueError("steps must be >= 1, got 0")

    monkeypatch.setattr(cli, "cmd_schema", bad_value)
    assert main(["schema"]) == 2
    assert capsys.readouterr().err == "lpac-physics: error: steps must be >= 1, got 0\n"


# records the calling thread's signal mask at every subprocess start while MuJoCo is imported
MUJOCO_IMPORT_SCRIPT = """\
import signal, subprocess, sys
masks = []
original = subprocess.Popen._execute_child
def recording(self, *args, **kwargs):
    masks.append(signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, []))
    return original(self, *args, **kwargs)
subprocess.Popen._execute_child = recording
import lpac_physics.physics.swarm
print(len(masks), all(masks))
"""


def test_mujoco_is_imported_with_sigint_blocked_in_the_probes_it_starts() -> None:
    """With MUJOCO_GL unset, mujoco's GLFW binding starts child Pythons to probe library
    versions; a Ctrl-C while one started up ended it with a "Fatal Python error" on the
    terminal. Every process started during the import must start with SIGINT blocked."""
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    done = subprocess.run([sys.executable, "-c", MUJOCO_IMPORT_SCRIPT], capture_output=True,
                          text=True, env=env, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    started, all_blocked = done.stdout.split()
    if started == "0":
        pytest.skip("importing mujoco started no process here (no GLFW probe)")
    assert all_blocked == "True", done.stdout


def test_the_viewers_server_ignores_ctrl_c_meant_for_its_parent() -> None:
    """A terminal's Ctrl-C reaches the Meshcat server too; the command that started it handles
    it and closes the server, so the server must not die of it."""
    pytest.importorskip("meshcat")
    from lpac_physics.viz.meshcat_viewer import MeshcatServer

    with MeshcatServer() as server:
        os.kill(server.pid, signal.SIGINT)
        time.sleep(1.0)
        assert server._proc.poll() is None, "the server died of SIGINT"
        status = Path(f"/proc/{server.pid}/status").read_text()
        ignored = int(next(line.split()[1] for line in status.splitlines()
                           if line.startswith("SigIgn")), 16)  # fmt: skip
        assert ignored & (1 << (signal.SIGINT - 1))


POOL_SCRIPT = """\
import sys, time
from pathlib import Path
from lpac_physics.parallel import ProcessMap

if __name__ == "__main__":
    try:
        for i, _ in ProcessMap(2)(time.sleep, [600.0, 0.0]):
            Path(sys.argv[1]).write_text(str(i))
    except KeyboardInterrupt:
        sys.exit(130)
"""


def test_ctrl_c_stops_a_process_map_without_worker_tracebacks(tmp_path: Path) -> None:
    """One worker is idle, the other is 600 s into its task when Ctrl-C reaches the group: the
    idle one must not die with a traceback of its own, the busy one must be stopped now."""
    script = tmp_path / "pool.py"
    script.write_text(POOL_SCRIPT, encoding="utf-8")
    first = tmp_path / "first-result"
    # 0.5 s after the first result the finished worker is back waiting for work
    ended = interrupt_when([str(script), str(first)], first.exists, [sys.executable], 0.5)
    assert first.read_text() == "1"
    assert ended.returncode == 130, ended.stderr
    assert ended.stderr == ""


CLOSE_SCRIPT = """\
import os, signal, threading, time
from lpac_physics.parallel import ProcessMap

if __name__ == "__main__":
    # Ctrl-C while the workers are still starting: every task is queued, none runs
    threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT)).start()
    try:
        for _ in ProcessMap(2)(time.sleep, [5.0] * 6):
            pass
    except KeyboardInterrupt:
        time.sleep(1.0)  # the pool's thread notices, and fails the futures it still holds
"""


def test_stopping_a_process_map_with_queued_tasks_prints_nothing(tmp_path: Path) -> None:
    """Stopped with tasks queued (Ctrl-C in the first seconds of ``generate --workers 2``), the
    pool's thread must not print an InvalidStateError traceback for a cancelled future."""
    script = tmp_path / "close.py"
    script.write_text(CLOSE_SCRIPT, encoding="utf-8")
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                          env=env, timeout=120)  # fmt: skip
    assert done.returncode == 0 and done.stderr == "", done.stderr


def _running(pid: int) -> bool:
    """``pid`` exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("after_s", [0.3, 0.8, 1.5, 3.0])
def test_ctrl_c_at_any_moment_of_a_parallel_generate_is_one_line(
    scenario: Path, tmp_path: Path, after_s: float
) -> None:
    """From the console script's first imports (PyTorch, MuJoCo: the first second or so) to
    the workers' first worlds, Ctrl-C ends `generate --workers 2` with the one line."""
    out = tmp_path / "data"
    args = ["generate", str(scenario), "--out", str(out), "--worlds", "200", "--workers", "2",
            "--quiet"]  # fmt: skip
    ended = interrupt_when(args, lambda: True, settle_s=after_s)
    assert_interrupted(ended)


def test_workers_die_with_a_parent_killed_by_sigkill(tmp_path: Path) -> None:
    """kill -9 of a job (or the OOM killer) leaves no worker running on."""
    script = tmp_path / "pool.py"
    script.write_text(POOL_SCRIPT, encoding="utf-8")
    first = tmp_path / "first-result"
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(script), str(first)], env=env,
                            start_new_session=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not first.exists():  # both workers have started
            assert proc.poll() is None and time.monotonic() < deadline, "the pool did not start"
            time.sleep(0.05)
        children = _children(proc.pid)  # the workers and multiprocessing's resource tracker
        lines = {c: Path(f"/proc/{c}/cmdline").read_bytes().decode(errors="replace")
                 for c in children}  # fmt: skip
        workers = [c for c in children if "spawn_main" in lines[c]]
        assert len(workers) == 2, lines
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        deadline = time.monotonic() + 10
        while alive := [c for c in children if _running(c)]:
            assert time.monotonic() < deadline, f"outlived the parent: {[lines[c] for c in alive]}"
            time.sleep(0.05)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def code_enums() -> list[type]:
    """Every CodeEnum the package defines."""
    from lpac_physics.enums import CodeEnum
    from lpac_physics.mavlink import fleet, px4  # noqa: F401  (imported: they define some)
    from lpac_physics.physics import swarm  # noqa: F401

    found, todo = [], list(CodeEnum.__subclasses__())
    while todo:
        cls = todo.pop()
        found.append(cls)
        todo.extend(cls.__subclasses__())
    return found


def test_numpy_runs_no_python_code_on_code_enum_members() -> None:
    """NumPy clears any error raised while it looks up ``__array_ufunc__`` on an operand's type,
    so a Ctrl-C handled in Python code run by that lookup is lost (``lpac_physics.enums``). On
    Python 3.11 an IntEnum's lookup runs ``EnumType.__getattr__``; a CodeEnum's runs none."""
    classes = code_enums()
    assert {c.__name__ for c in classes} >= {"Mode", "Setpoint", "MainMode", "AutoMode",
                                             "OffboardLossAction"}  # fmt: skip
    codes = np.arange(8, dtype=np.int8)
    calls: list[str] = []

    def profile(frame, event, arg) -> None:
        if event == "call":
            calls.append(f"{frame.f_code.co_filename}:{frame.f_code.co_name}")

    for cls in classes:
        members = list(cls)
        first, last = members[0], members[-1]
        sys.setprofile(profile)
        try:
            same, above, either = codes == first, codes >= last, first == codes
            codes[same] = last
        finally:
            sys.setprofile(None)
        assert calls == [], f"{cls.__name__}: NumPy ran Python code: {calls}"
        assert same.dtype == bool and above.shape == either.shape == (8,)
        assert all(getattr(cls, m.name) is m and cls(int(m)) is m for m in cls)
        with pytest.raises(AttributeError, match="no attribute 'NOT_A_MEMBER'"):
            cls.NOT_A_MEMBER  # noqa: B018  (the lookup is the test)


def sigint_delivery():
    """``benchmarks/sigint_delivery.py`` as a module: the test counts with the benchmark's own
    code."""
    import importlib.util

    path = Path(__file__).parents[1] / "benchmarks" / "sigint_delivery.py"
    spec = importlib.util.spec_from_file_location("sigint_delivery", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow  # 10 to 40 s here (2026-12-18)
def test_no_sigint_to_a_serving_loop_is_lost(tmp_path: Path) -> None:
    """300 SIGINTs to `serve`'s loop (8 MuJoCo drones at 2x, no client), each sent once the
    last was answered: every one raises KeyboardInterrupt within 2 s. With Python's own enum
    lookup, 10 and 34 of 1000 were lost, raised inside NumPy's attribute lookup and cleared
    there (``benchmarks/sigint_delivery.py``, whose counting this is)."""
    import random

    bench = sigint_delivery()
    script = tmp_path / "catching_server.py"
    script.write_text(bench.CHILD, encoding="utf-8")
    sent, lost = bench.lost_signals(script, "c", 300, random.Random(0))
    assert (sent, lost) == (300, 0), f"{lost} of {sent} SIGINTs raised no KeyboardInterrupt"
