"""PyTorch's thread count does not change an LPAC run, with MKL's strict CNR, which the command
line asks for.

MKL reads ``MKL_CBWR`` at its first call, and this test process has made many by now, so each
check runs in a fresh process of its own."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# prints whether products are thread-invariant, and that the check left the thread count be
CHECK_PRODUCTS = """
import json, sys
from lpac_physics.policy.threads import products_thread_invariant, request_thread_invariant_products
if sys.argv[1] == "strict":
    request_thread_invariant_products()
import torch
torch.set_num_threads(3)
invariant = products_thread_invariant()
print(json.dumps({"invariant": invariant, "threads_after": torch.get_num_threads()}))
"""

# an LPAC run (the quick start's world and policy, kinematic) on 2 threads, on 1, and with the
# count changed during it; prints each run's final positions and cost series
LPAC_RUNS = """
import json, torch
from lpac_physics.policy.threads import request_thread_invariant_products
request_thread_invariant_products()
from lpac_physics.config import load_scenario
from lpac_physics.sim.experiment import run_scenario

class Switching:
    def __init__(self):
        self.seen = []
    def on_start(self, run): pass
    def on_step(self, state):
        torch.set_num_threads(1 if state.step % 7 in (3, 4, 5) else 2)
        self.seen.append(torch.get_num_threads())
    def on_end(self, result): pass

scenario = load_scenario("scenarios/quickstart.toml").replace(
    **{"run.steps": 40, "run.backend": "kinematic"})
out = {}
for name, threads in (("two", 2), ("one", 1), ("switching", 2)):
    torch.set_num_threads(threads)
    observer = Switching() if name == "switching" else None
    (result,) = run_scenario(scenario, observer=observer)
    out[name] = [result.final_positions_m.tolist(), list(result.normalized_cost)]
    if observer is not None:
        out["threads_seen"] = sorted(set(observer.seen))
print(json.dumps(out))
"""


def fresh_env(**settings: str) -> dict[str, str]:
    """This process's environment without ``MKL_CBWR`` (the command line, run in-process by
    other tests, may have set it here), plus ``settings``."""
    return {**{k: v for k, v in os.environ.items() if k != "MKL_CBWR"}, **settings}


def python(script: str, *args: str, mkl_cbwr: str | None = None,
           env: dict[str, str] | None = None) -> dict:  # fmt: skip
    settings = {**(env or {}), **({} if mkl_cbwr is None else {"MKL_CBWR": mkl_cbwr})}
    done = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True,
                          cwd=REPO, env=fresh_env(**settings), timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.splitlines()[-1])


def test_with_strict_cnr_products_do_not_depend_on_the_thread_count() -> None:
    assert python(CHECK_PRODUCTS, "strict") == {"invariant": True, "threads_after": 3}


def test_without_strict_cnr_they_do_and_the_check_sees_it() -> None:
    plain = python(CHECK_PRODUCTS, "plain")
    if plain["invariant"]:
        pytest.skip("this CPU's MKL gives thread-invariant products by default: nothing to show")
    assert plain == {"invariant": False, "threads_after": 3}


def test_a_user_set_mkl_cbwr_is_kept() -> None:
    kept = python("import os\nfrom lpac_physics.policy.threads import "
                  "request_thread_invariant_products as r\nr()\nimport json\n"
                  "print(json.dumps(os.environ['MKL_CBWR']))", mkl_cbwr="COMPATIBLE")  # fmt: skip
    assert kept == "COMPATIBLE"


def lpac_run(tmp_path: Path, threads: int) -> dict:
    """``lpac-physics run`` of the quick start (kinematic, 40 steps) on ``threads`` threads."""
    out = tmp_path / f"threads-{threads}"
    env = fresh_env(OMP_NUM_THREADS=str(threads))  # PyTorch's thread count
    done = subprocess.run([sys.executable, "-m", "lpac_physics.cli", "run",
                           "scenarios/quickstart.toml", "--backend", "kinematic", "--steps", "40",
                           "--out", str(out), "--quiet"], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    return json.loads((out / "summary.json").read_text())["controllers"]["lpac"]


def test_the_command_line_gives_the_same_lpac_run_on_one_and_two_threads(tmp_path: Path) -> None:
    one, two = lpac_run(tmp_path, 1), lpac_run(tmp_path, 2)
    assert one["final_positions"] == two["final_positions"]
    assert one["normalized_cost"] == two["normalized_cost"]


# PyTorch's thread count after Numba's threading layer has started, with OMP_NUM_THREADS=1
AFTER_NUMBA = """
import json, sys
import numba, numpy as np, torch
from lpac_physics.policy.threads import start_numba_keeping_torch_threads
if sys.argv[1] == "kept":
    start_numba_keeping_torch_threads()

@numba.njit(parallel=True)
def total(x):
    s = 0.0
    for i in numba.prange(x.size):
        s += x[i]
    return s

total(np.ones(1000))  # the first parallel kernel starts the layer, if nothing did before
print(json.dumps({"torch": torch.get_num_threads(), "layer": numba.threading_layer(),
                  "numba": numba.get_num_threads()}))
"""


def test_omp_num_threads_holds_for_pytorch_once_numba_has_started() -> None:
    env = {"OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "2"}
    plain = python(AFTER_NUMBA, "plain", env=env)
    if plain["torch"] == 1:
        pytest.skip(f"Numba's {plain['layer']} layer leaves PyTorch's count alone here")
    assert python(AFTER_NUMBA, "kept", env=env) == {**plain, "torch": 1}


# the thread counts the LPAC policy saw in a CLI evaluation where C-CVT's kernels ran first
COUNTS_SEEN = """
import json, sys
import torch
from lpac_physics.policy import lpac_controller
seen = set()
actions = lpac_controller.LPACController.actions
def counting(self, observation):
    seen.add(torch.get_num_threads())
    return actions(self, observation)
lpac_controller.LPACController.actions = counting
from lpac_physics.cli import main
assert main(["eval", "scenarios/quickstart.toml", "--backend", "kinematic", "--steps", "5",
             "--worlds", "1", "--workers", "1", "--controller", "centralized-cvt", "--controller",
             "lpac", "--out", sys.argv[1], "--quiet"]) == 0
print(json.dumps(sorted(seen)))
"""


def test_the_command_line_keeps_omp_num_threads_for_the_policy(tmp_path: Path) -> None:
    """C-CVT's kernels run before the policy's first step: without ``LPACController`` keeping
    the count (``start_numba_keeping_torch_threads``) the policy saw 2 threads."""
    assert python(COUNTS_SEEN, str(tmp_path / "run"), env={"OMP_NUM_THREADS": "1"}) == [1]


@pytest.mark.slow
def test_an_lpac_run_is_the_same_on_any_thread_count_and_when_it_changes_during_the_run() -> None:
    runs = python(LPAC_RUNS)
    assert runs["threads_seen"] == [1, 2]  # the count did change during the run
    assert runs["one"] == runs["two"]  # bit for bit: positions and the whole cost series
    assert runs["switching"] == runs["two"]
