"""PyTorch's thread count does not change an LPAC run (with MKL's strict CNR, which the command
line asks for), so a page on the CPU can be lent a thread while it draws.

MKL reads ``MKL_CBWR`` at its first call, and this test process has made many by now, so each
check runs in a fresh process of its own."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from functools import partial
from pathlib import Path

import pytest
from test_drawing_process import KeepingSink
from test_viewer import run_with, small_run

from lpac_physics.viz.drawing_process import DrawingProcess, Pacing
from lpac_physics.viz.observer import VizObserver

REPO = Path(__file__).resolve().parents[1]

# prints whether products are thread-invariant, then what the lender did
CHECK_LENDER = """
import json, sys
from lpac_physics.policy.threads import (TorchThreadLender, products_thread_invariant,
                                         request_thread_invariant_products)
if sys.argv[1] == "strict":
    request_thread_invariant_products()
lender = TorchThreadLender()
lender.lend()  # PyTorch not imported yet: nothing to lend
not_imported = lender.lent
import torch
torch.set_num_threads(3)
invariant = products_thread_invariant()
assert torch.get_num_threads() == 3  # the check restores the count
lender.lend()
during = torch.get_num_threads()
lender.give_back()
print(json.dumps({"invariant": invariant, "not_imported": not_imported, "during": during,
                  "after": torch.get_num_threads()}))
"""

# an LPAC run (the quick start's world and policy, kinematic) on 2 threads, on 1, and with the
# count changed during it as the live view's lender does; prints each run's final positions
# and cost series
LPAC_RUNS = """
import json, torch
from lpac_physics.policy.threads import TorchThreadLender, request_thread_invariant_products
request_thread_invariant_products()
from lpac_physics.config import load_scenario
from lpac_physics.sim.experiment import run_scenario

class Lending:
    def __init__(self):
        self.lender, self.lent = TorchThreadLender(), []
    def on_start(self, run): pass
    def on_step(self, state):
        if state.step % 7 == 3:
            self.lender.lend()
        elif state.step % 7 == 6:
            self.lender.give_back()
        self.lent.append(torch.get_num_threads())
    def on_end(self, result):
        self.lender.give_back()

scenario = load_scenario("scenarios/quickstart.toml").replace(
    **{"run.steps": 40, "run.backend": "kinematic"})
out = {}
for name, threads in (("two", 2), ("one", 1), ("lent", 2)):
    torch.set_num_threads(threads)
    observer = Lending() if name == "lent" else None
    (result,) = run_scenario(scenario, observer=observer)
    out[name] = [result.final_positions_m.tolist(), list(result.normalized_cost)]
    if observer is not None:
        out["threads_seen"] = sorted(set(observer.lent))
print(json.dumps(out))
"""


def python(script: str, *args: str, mkl_cbwr: str | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "MKL_CBWR"}
    if mkl_cbwr is not None:
        env["MKL_CBWR"] = mkl_cbwr
    done = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


def test_with_strict_cnr_products_do_not_depend_on_the_thread_count_and_a_thread_is_lent() -> None:
    strict = python(CHECK_LENDER, "strict")
    assert strict == {"invariant": True, "not_imported": False, "during": 2, "after": 3}


def test_without_strict_cnr_the_lender_lends_nothing() -> None:
    plain = python(CHECK_LENDER, "plain")
    if plain["invariant"]:
        pytest.skip("this CPU's MKL gives thread-invariant products by default: nothing to show")
    assert plain == {"invariant": False, "not_imported": False, "during": 3, "after": 3}


def test_a_user_set_mkl_cbwr_is_kept() -> None:
    kept = python("import os\nfrom lpac_physics.policy.threads import "
                  "request_thread_invariant_products as r\nr()\nimport json\n"
                  "print(json.dumps(os.environ['MKL_CBWR']))", mkl_cbwr="COMPATIBLE")  # fmt: skip
    assert kept == "COMPATIBLE"


@pytest.mark.slow
def test_an_lpac_run_is_the_same_on_any_thread_count_and_when_it_changes_during_the_run() -> None:
    runs = python(LPAC_RUNS)
    assert runs["threads_seen"] == [1, 2]  # the lender did change the count during the run
    assert runs["one"] == runs["two"]  # bit for bit: positions and the whole cost series
    assert runs["lent"] == runs["two"]


class RecordingLender:
    def __init__(self, live: list[DrawingProcess]) -> None:
        self.live, self.calls = live, []

    def lend(self) -> None:
        self.calls.append(("lend", self.live[0].loop_loss.costing))

    def give_back(self) -> None:
        self.calls.append(("give_back", self.live[0].loop_loss.costing))


UNPACED = Pacing(min_interval_s=0.0, unwatched_interval_s=0.0, duty=1.0, viewer_duty=1.0,
                 loop_duty=1.0)  # fmt: skip


def lending_run(tmp_path: Path, on_cpu: bool) -> tuple[DrawingProcess, RecordingLender]:
    scenario, field, starts = small_run(steps=600)
    holder: list[DrawingProcess] = []
    lender = RecordingLender(holder)
    sink = partial(KeepingSink, tmp_path / "d.pkl", viewers=1, on_cpu=on_cpu, viewers_s=0.01)
    live = DrawingProcess(sink, pacing=UNPACED, lender=lender)
    holder.append(live)
    with VizObserver([live]) as observer:
        run_with(observer, scenario, field, starts)
    assert live.error is None and live.frames >= 3
    return live, lender


def test_a_thread_is_lent_while_a_page_on_the_cpu_draws_a_frame(tmp_path: Path) -> None:
    """Lent in the step that sends a frame to a page that drew the last on the CPU (the frame
    is then busy), given back once the frame has stopped costing the loop (busy and settling
    over); the last frame's at the run's end."""
    live, lender = lending_run(tmp_path, on_cpu=True)
    assert live.frames_lent >= 2
    assert [kind for kind, _ in lender.calls] == ["lend", "give_back"] * live.frames_lent
    assert all(costing for kind, costing in lender.calls if kind == "lend")
    back_while = [costing for kind, costing in lender.calls if kind == "give_back"]
    assert not any(back_while[:-1])


def test_no_thread_is_lent_for_a_page_that_draws_on_a_gpu(tmp_path: Path) -> None:
    live, lender = lending_run(tmp_path, on_cpu=False)
    assert lender.calls == [] and live.frames_lent == 0
