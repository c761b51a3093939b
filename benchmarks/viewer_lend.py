"""Whether lending a page on the CPU one PyTorch thread while it draws saves the run loop time,
per frame, measured in one run: frames alternately with one PyTorch thread fewer and without.

The quick start (16 MuJoCo drones, the shipped LPAC policy, PyTorch on its default threads) runs
with headless Chromium (SwiftShader) on its live page. From the step that sends a frame until
the step that sees it drawn, every other frame runs PyTorch on one thread fewer (thread-invariant
products, as the command line asks for, keep the run's result the same), so that the policy
need not wait at its parallel regions for the thread whose core the browser took. The live
view's meter (``viz.loop_loss``) estimates each frame's loss of loop time against the clean
steps before it, counting the slower steps on fewer threads too. The loop's duty is raised
(``--loop-duty``, default 15 %) for more frames a run. Alternating within a run cancels the
machine's drift, which separate runs cannot. Each run's first loop frame (always one without,
and dearer: the page's first frame) is left out.

python benchmarks/viewer_lend.py [--runs 3] [--steps 900] [--loop-duty 0.15]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import time

from viewer_overhead import CASES, CHROMIUM, case_world

from lpac_physics.policy.threads import products_thread_invariant, request_thread_invariant_products
from lpac_physics.viz.meshcat_viewer import LiveViewer


class LendingEveryOtherFrame(LiveViewer):
    """The live view, lending every other frame to a page on the CPU a PyTorch thread."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.lent_frames: list[bool] = []  # per frame sent to a page on the CPU: lent for
        self._threads = 0  # the count lent from, while lent

    def frame(self, snap) -> None:
        import torch

        super().frame(snap)
        if self.frames_on_cpu and not self._threads and self.loop_loss.in_flight:
            lend = len(self.lent_frames) % 2 == 1
            self.lent_frames.append(lend)
            if lend and torch.get_num_threads() >= 2:
                self._threads = torch.get_num_threads()
                torch.set_num_threads(self._threads - 1)

    def ready(self, step: int, steps: int, now_s: float) -> bool:
        due = super().ready(step, steps, now_s)
        if self._threads and not self.loop_loss.in_flight:
            self._give_back()
        return due

    def end(self, result) -> None:
        self._give_back()
        super().end(result)

    def _give_back(self) -> None:
        import torch

        if self._threads:
            torch.set_num_threads(self._threads)
            self._threads = 0


def one_run(steps: int, loop_duty: float) -> tuple[list[float], list[float], int]:
    """(losses of frames lent for, of frames not, frames) of one run, in seconds."""
    from lpac_physics.sim.registry import make_controller
    from lpac_physics.sim.runner import run_controller
    from lpac_physics.viz.drawing_process import Pacing
    from lpac_physics.viz.meshcat_viewer import MeshcatServer
    from lpac_physics.viz.observer import VizObserver

    case = CASES["quickstart"]
    scenario, field, starts = case_world(case, steps)
    server = MeshcatServer().start()
    live = LendingEveryOtherFrame(server.zmq_url, pacing=Pacing(loop_duty=loop_duty))
    losses: list[tuple[int, float]] = []  # (frames lent for when estimated, loss)
    meter_seen = [0]

    class Noting(VizObserver):
        def on_step(self, state) -> None:
            offered = len(live.lent_frames)  # a frame sent in this step is not estimated in it
            super().on_step(state)
            meter = live.loop_loss
            if meter.estimated != meter_seen[0]:  # a frame's estimate came in this step
                meter_seen[0] = meter.estimated
                losses.append((offered, meter.last_loss_s))

    chrome = subprocess.Popen([*CHROMIUM, server.web_url], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        time.sleep(3.0)  # the page loaded and connected
        observer = Noting([live])
        controller = make_controller(case.controller, scenario, field)
        run_controller(controller, scenario, field, starts, steps, observers=(observer,))
        observer.close()
    finally:
        chrome.terminate()
        chrome.wait()
        server.close()
    lent, plain = [], []
    for offered, loss in losses:
        # the estimate is of the latest frame sent to the page on the CPU; the run's first is
        # left out
        if offered >= 2:
            (lent if live.lent_frames[offered - 1] else plain).append(loss)
    return lent, plain, live.frames


def summary(name: str, losses: list[float]) -> str:
    if not losses:
        return f"{name}: no frames"
    mean = statistics.fmean(losses)
    se = statistics.stdev(losses) / len(losses) ** 0.5 if len(losses) > 1 else float("nan")
    return (f"{name}: {1000 * mean:.0f} +- {1000 * se:.0f} ms a frame (mean +- standard error, "
            f"{len(losses)} frames; median {1000 * statistics.median(losses):.0f} ms)")


def main() -> None:
    request_thread_invariant_products()  # before PyTorch's first product, as the CLI does
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--steps", type=int, default=900)
    parser.add_argument("--loop-duty", type=float, default=0.15)
    args = parser.parse_args()
    import torch

    if not products_thread_invariant():
        parser.error("PyTorch's products depend on the thread count here: lending a thread "
                     "would change the run (unset MKL_CBWR, or set it to AUTO,STRICT)")
    print(f"{time.strftime('%Y-%m-%d %H:%M')}, quick start, {args.steps} steps, loop duty "
          f"{args.loop_duty}, PyTorch threads {torch.get_num_threads()}")
    lent, plain = [], []
    for run in range(args.runs):
        more_lent, more_plain, frames = one_run(args.steps, args.loop_duty)
        lent += more_lent
        plain += more_plain
        print(f"run {run + 1}: {frames} frames; " + summary("lent", more_lent) + "; "
              + summary("not lent", more_plain))
    print(summary("all runs, lent", lent))
    print(summary("all runs, not lent", plain))


if __name__ == "__main__":
    main()
