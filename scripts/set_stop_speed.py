"""Writes a copy of a policy file with another stop speed (``Policy.stop_speed_mps``).

python scripts/set_stop_speed.py POLICY OUT --stop-speed 0.5

The weights, normalisation and training record are copied unchanged; the chosen value is
appended to ``info["stop_speed_history"]`` so the file says where it came from.
"""

from __future__ import annotations

import argparse

from lpac_physics.policy.policy_file import load_policy, save_policy, with_stop_speed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("policy")
    parser.add_argument("out")
    parser.add_argument("--stop-speed", type=float, required=True, help="m/s; 0 turns it off")
    parser.add_argument("--why", default="", help="a note kept in the file's info")
    args = parser.parse_args()
    policy = with_stop_speed(load_policy(args.policy), args.stop_speed)
    history = list(policy.info.get("stop_speed_history", []))
    history.append({"stop_speed_mps": args.stop_speed, "source": args.policy, "why": args.why})
    policy.info = {**policy.info, "stop_speed_history": history}
    save_policy(policy, args.out)
    print(f"{args.out}: {args.policy} with stop_speed_mps = {args.stop_speed}")


if __name__ == "__main__":
    main()
