"""Averages the weights of policies from one training run (stochastic weight averaging).

python scripts/average_policies.py OUT POLICY [POLICY ...] [--bn-data DATA --bn-samples 256]

The policies must share the architecture, map geometry and action normalisation (epochs of one
run, or a run and the file it started from). Parameters are averaged; so are the BatchNorm
running statistics, unless ``--bn-data`` is given: then the CNN's are recomputed in one pass over
that many random samples of an expert dataset (the averaged weights' own statistics).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from lpac_physics.learning.dataset import load_dataset
from lpac_physics.learning.train import cnn_map_batches, recompute_cnn_batchnorm
from lpac_physics.policy.policy_file import Policy, load_policy, save_policy

BATCH = 16


def average(policies: list[Policy]) -> Policy:
    first = policies[0]
    for p in policies[1:]:
        if (p.model.config, p.window_cells, p.action_mean, p.action_std) != (
            first.model.config, first.window_cells, first.action_mean, first.action_std
        ):  # fmt: skip
            raise ValueError("policies differ in architecture, maps or normalisation")
    states = [p.model.state_dict() for p in policies]
    mean = {}
    for key, value in states[0].items():
        stacked = torch.stack([s[key] for s in states])
        mean[key] = stacked.max(0).values if not value.is_floating_point() else stacked.mean(0)
    first.model.load_state_dict(mean)
    return first


def recompute_batchnorm(policy: Policy, data_dir: str, samples: int, seed: int) -> None:
    data = load_dataset(data_dir)
    chosen = np.sort(np.random.default_rng(seed).choice(len(data), size=samples, replace=False))
    recompute_cnn_batchnorm(policy.model, cnn_map_batches(data, chosen, BATCH))
    policy.model.eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("out")
    parser.add_argument("policies", nargs="+")
    parser.add_argument("--bn-data", help="expert dataset to recompute BatchNorm statistics on")
    parser.add_argument("--bn-samples", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(2)
    policy = average([load_policy(p) for p in args.policies])
    if args.bn_data:
        recompute_batchnorm(policy, args.bn_data, args.bn_samples, args.seed)
    policy.info = {**policy.info, "averaged_from": list(args.policies),
                   "batchnorm": f"recomputed on {args.bn_samples} samples of {args.bn_data}"
                   if args.bn_data else "averaged"}  # fmt: skip
    save_policy(policy, args.out)
    print(f"{args.out}: the mean of {len(args.policies)} policies")


if __name__ == "__main__":
    main()
