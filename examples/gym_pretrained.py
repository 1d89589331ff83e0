"""Run a shipped policy in the gymnasium adapter, carrying its recurrent state.

    python examples/gym_pretrained.py [--policy constvel-tgrf-orca] [--cases 10]

The gym env runs test case k after ``reset(options={"case_id": k})``: the same episodes as the
500-case protocol, so the success rate here is that of the first cases of ``crowdrl.evaluate``.
"""

from __future__ import annotations

import argparse

from crowdrl.policy import list_pretrained, load


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="constvel-tgrf-orca", choices=list_pretrained())
    ap.add_argument("--cases", type=int, default=10)
    args = ap.parse_args()
    policy = load(f"pretrained:{args.policy}")
    env, actor = policy.make_gym_env(), policy.gym_actor()
    successes = 0
    for case in range(args.cases):
        obs, info = env.reset(options={"case_id": case})
        actor.reset()  # a new episode: the policy's GRU starts from zero
        ret, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(actor(obs))
            ret, done = ret + reward, terminated or truncated
        successes += info["outcome"] == "goal"
        print(f"case {case}: {info['outcome']:9s} after {info['time']:5.2f} s, return {ret:6.2f}")
    print(f"{args.policy}: {successes}/{args.cases} reached the goal")


if __name__ == "__main__":
    main()
