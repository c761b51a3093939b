"""The LPAC training recipe for a machine with one GPU and many cores, in one command.

On that machine it generates the expert data on its cores (no data travels to it), then trains
the paper's network on the GPU in bfloat16 with a large batch, the learning-rate warm-up, cosine
decay and the weights' moving average, keeping every epoch's policy for the closed-loop choice:

    python scripts/gpu_recipe.py --out OUT            # OUT/data, OUT/train (checkpoints, epochs)

Everything it writes resumes: run the same command again after an interruption. Bring back
``OUT/train/epoch-*.pt`` and ``OUT/train/losses.csv`` (about 7 MB each policy) and choose among
them with ``lpac-physics eval --worlds 40 --seed 2000`` on a CPU. The defaults are sized for one
H100 and 16 cores in about 9 minutes: 1,100 worlds (about 100,000 samples) generated on 16
processes, then epochs of batch 512.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from lpac_physics.config import load_scenario
from lpac_physics.learning.allocator import retain_freed_memory
from lpac_physics.learning.dataset import GenerationSpec, generate
from lpac_physics.learning.train import Trainer, TrainSpec
from lpac_physics.parallel import make_parallel_map
from lpac_physics.policy.model import LPACConfig


def parse(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path, help="folder for data and training")
    p.add_argument("--scenario", help="scenario TOML (default: the paper's setting)")
    p.add_argument("--worlds", type=int, default=1100, help="expert worlds to generate")
    p.add_argument("--seed", type=int, default=0, help="base seed of the training worlds")
    p.add_argument("--workers", type=int, default=16, help="generation processes")
    p.add_argument("--epochs", type=int, default=12)
    p.add_argument("--batch", type=int, default=512, help="samples (graphs of N robots) a step")
    p.add_argument("--lr", type=float, default=1e-3, help="peak learning rate")
    p.add_argument("--warmup-steps", type=int, default=300)
    p.add_argument("--device", default="cuda", help="cuda (default), cuda:N or cpu")
    p.add_argument("--precision", choices=("bf16", "fp32"), default="bf16")
    p.add_argument("--init-cnn", help="start the CNN from this policy file")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    retain_freed_memory()
    scenario = load_scenario(args.scenario)
    start = time.perf_counter()
    report = generate(args.out / "data", scenario, GenerationSpec(worlds=args.worlds,
                      seed=args.seed), make_parallel_map(args.workers))  # fmt: skip
    generated = time.perf_counter()
    print(f"data: {report.generated} worlds generated, {report.samples} samples in "
          f"{generated - start:.0f} s", flush=True)
    spec = TrainSpec(epochs=args.epochs, batch_samples=args.batch, lr=args.lr,
                     warmup_steps=args.warmup_steps, device=args.device,
                     bf16=args.precision == "bf16", save_epochs=True, seed=args.seed)  # fmt: skip
    trainer = Trainer(args.out / "data", args.out / "train", spec, LPACConfig(),
                      init_cnn=args.init_cnn)  # fmt: skip
    for h in trainer.run():
        print(f"epoch {h.epoch:>3}: train {h.train_loss:.4f}  val {h.val_loss:.4f}  "
              f"{h.samples_per_s:.0f} samples/s", flush=True)
    print(f"trained in {time.perf_counter() - generated:.0f} s; policies in {args.out / 'train'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
