"""Timings of the learned controller at the paper's setting (1024 m world, 32 robots):
``lpac-physics bench --policy``. Weights do not change the timings, so a freshly initialised
network of the default architecture is timed unless a policy file is given.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lpac_physics.bench import median_ms, step_ms
from lpac_physics.comm.graph import disk_graph
from lpac_physics.config import Scenario
from lpac_physics.learning.dataset import GenerationSpec, expert_episode, generate
from lpac_physics.parallel import ProcessMap
from lpac_physics.policy.inference import InferenceModel
from lpac_physics.policy.lpac_controller import graph_tensors
from lpac_physics.policy.maps import MapBuilder, MapSpec
from lpac_physics.policy.model import LPAC
from lpac_physics.policy.policy_file import Policy, load_policy, save_policy
from lpac_physics.sensing.sensed import SensedMaps
from lpac_physics.sim.worlds import build_field, initial_positions, scenario_rngs


def _policy_path(path: str | None, tmp: Path) -> Path:
    if path:
        return Path(path)
    torch.manual_seed(0)
    out = tmp / "untrained.pt"
    save_policy(Policy(LPAC()), out)
    return out


def lpac_figures(repeats: int = 100, policy_path: str | None = None) -> dict[str, float]:
    scenario = Scenario()
    world_rng, robots_rng = scenario_rngs(scenario.seed)
    field = build_field(scenario, world_rng)
    starts = initial_positions(scenario, field, robots_rng)
    with tempfile.TemporaryDirectory() as tmp:
        path = _policy_path(policy_path, Path(tmp))
        figures = {"ms_step_lpac": step_ms(f"lpac:{path}", scenario, field, starts, repeats)[0]}
        policy = load_policy(path)
    sensed = SensedMaps(field, len(starts))
    for k in range(40):  # a partly explored map, as mid-run
        sensed.sense_square(starts + k * np.array([2.0, 1.0]), scenario.sensor.fov_m)
    graph = disk_graph(starts, scenario.comm.range_m)
    builder = MapBuilder(MapSpec(comm_range_m=scenario.comm.range_m), field.shape, 1.0)
    figures["ms_lpac_maps"] = median_ms(lambda: builder.build(sensed, starts, graph), repeats)
    maps = torch.from_numpy(builder.build(sensed, starts, graph))
    pos = torch.from_numpy((starts / 1024.0).astype(np.float32))
    edge_index, edge_weight = graph_tensors(graph)
    fast = InferenceModel(policy.model)
    figures["ms_lpac_network"] = median_ms(lambda: fast(maps, pos, edge_index, edge_weight),
                                            repeats)  # fmt: skip
    plain = policy.model.eval()

    def plain_forward() -> None:
        with torch.inference_mode():
            plain(maps, pos, edge_index, edge_weight)

    figures["ms_lpac_network_plain_fp32"] = median_ms(plain_forward, repeats)
    figures["lpac_network_bf16"] = float(fast.bf16)
    return figures


def datagen_figures() -> dict[str, float]:
    """Expert samples per second: one world in this process, and 4 worlds on 2 processes."""
    scenario = Scenario()
    spec = GenerationSpec(worlds=4, seed=12345)
    expert_episode(scenario.replace(**{"run.steps": 10}), spec)  # compile
    t = time.perf_counter()
    samples = len(expert_episode(scenario.replace(seed=1), spec)["steps"])
    figures = {"datagen_samples_per_s_1_process": samples / (time.perf_counter() - t)}
    with tempfile.TemporaryDirectory() as tmp:
        report = generate(tmp, scenario, spec, ProcessMap(2), progress=False)
    figures["datagen_samples_per_s_2_processes"] = report.samples_per_s
    return figures


def train_figures(
    batches: int = 8, batch_samples: int = 64, retain_memory: bool = True,
    precisions: tuple[str, ...] = ("bf16", "fp32"),
    modes: tuple[str, ...] = ("full", "frozen-conv", "frozen-cnn", "cached-features"),
) -> dict[str, float]:  # fmt: skip
    """Training samples (graphs of 32 robots) per second for each of ``modes`` (``TrainSpec``)
    and ``precisions`` (bfloat16 autocast, float32), with the allocator setting ``train`` uses
    (``learning.allocator``) unless ``retain_memory`` is False (it is process-wide: compare in
    separate processes). "cached-features" times the graph filters and head on given CNN
    features, as that mode trains after its one pass of the CNN."""
    from lpac_physics.learning.allocator import retain_freed_memory
    from lpac_physics.learning.batching import Batch
    from lpac_physics.learning.train import frozen_part, training_forward
    from lpac_physics.policy.graph_filter import shift_operator

    if retain_memory:
        retain_freed_memory()
    n = 32 * batch_samples
    gen = torch.Generator().manual_seed(0)
    src = torch.randint(0, n, (4 * n,), generator=gen)
    edge_index = torch.stack([src, (src + 1) % n])
    common = {"positions": torch.rand(n, 2, generator=gen), "edge_index": edge_index,
              "edge_weight": shift_operator(edge_index, n),
              "targets": torch.randn(n, 2, generator=gen)}  # fmt: skip
    maps = torch.rand(n, 4, 32, 32, generator=gen)
    figures = {}
    for mode in modes:
        for precision in precisions:
            bf16 = {"bf16": True, "fp32": False}[precision]
            model = LPAC().train()
            if mode == "cached-features":
                features = model.cnn.eval()(maps).detach()
                batch = Batch(maps=None, features=features, **common)
            else:
                batch = Batch(maps=maps, **common)
            frozen = frozen_part(model, mode)
            if frozen is not None:
                frozen.eval().requires_grad_(False)
            params = [p for p in model.parameters() if p.requires_grad]
            opt = torch.optim.Adam(params, lr=1e-4, weight_decay=1e-3)

            def step(model: LPAC = model, opt: torch.optim.Optimizer = opt, bf16: bool = bf16,
                     batch: Batch = batch) -> None:  # fmt: skip
                out = training_forward(model, batch, bf16)
                loss = torch.nn.functional.mse_loss(out, batch.targets)
                opt.zero_grad()
                loss.backward()
                opt.step()

            ms = median_ms(step, batches)
            name = "" if mode == "full" else f"{mode.replace('-', '_')}_"
            figures[f"train_{name}samples_per_s_{precision}"] = batch_samples / (ms / 1e3)
    return figures
