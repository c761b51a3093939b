"""How fast policies command the robots where the expert stops, and how far off they are early.

For every world of an expert dataset (``lpac-physics generate``; use worlds no policy trained
on), two sets of states: the world's last sample (its converged state, where Clairvoyant
commands 0) and its 11th sample (step 50, where Clairvoyant mostly flies at the speed limit).
For each policy it prints the mean commanded speed |u| over all robots of those states, against
the expert's, and the mean error |u - u_expert|, in m/s. The network runs as training runs it
(``training_forward``, eval mode, no symmetry).

python scripts/policy_rest_speed.py DATA POLICY [POLICY ...]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from lpac_physics.learning.batching import collate
from lpac_physics.learning.dataset import load_dataset
from lpac_physics.learning.train import training_forward
from lpac_physics.policy.policy_file import load_policy

EARLY_SAMPLE = 10  # the 11th sample of a world: step 50 with samples every 5 steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("data", help="expert dataset folder")
    parser.add_argument("policies", nargs="+", help="policy files")
    args = parser.parse_args()
    torch.set_num_threads(1)
    data = load_dataset(args.data)
    world = data.world
    last = np.flatnonzero(np.r_[world[1:] != world[:-1], True])
    first = np.flatnonzero(np.r_[True, world[1:] != world[:-1]]) + EARLY_SAMPLE
    print(f"{args.data}: {len(last)} worlds")
    for path in args.policies:
        policy = load_policy(path)
        model = policy.model.eval()
        for name, samples in (("converged", last), ("step 50", first)):
            with torch.inference_mode():
                batch = collate(data, samples, policy.action_mean, policy.action_std)
                u = policy.to_velocity(training_forward(model, batch, False)).numpy()
            expert = data.actions[samples].reshape(-1, 2)
            print(f"{path} {name:>9}: expert |u| {np.linalg.norm(expert, axis=1).mean():.3f}, "
                  f"policy |u| {np.linalg.norm(u, axis=1).mean():.3f}, "
                  f"error {np.linalg.norm(u - expert, axis=1).mean():.3f} m/s")


if __name__ == "__main__":
    main()
