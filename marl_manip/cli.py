"""``marl-manip`` command line.

Commands:
    demo    a short random-policy rollout of the default task (and of the scripted oracle): prints the
            success ratios and writes a rendered frame. ``make train`` runs this until the trainer lands.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main"]


def _demo(args: argparse.Namespace) -> int:
    import imageio.v2 as imageio

    from marl_manip.envs import CooperativeCarryEnv, JacobianOracle, episode_outcomes

    env = CooperativeCarryEnv(num_envs=args.episodes, seed=args.seed)
    random = episode_outcomes(env)
    oracle = episode_outcomes(env, JacobianOracle(env))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frame_path = out / "carry_frame.png"
    imageio.imwrite(frame_path, env.render(0))
    print(f"task: {env.n_agents} x {env.config.robot}, {env.config.dynamics}, reward {env.config.reward}, "
          f"{env.num_actions} actions per agent")
    for name, res in (("random policy", random), ("scripted oracle", oracle)):
        print(f"{name:>16}: success ratio {res['success'].float().mean():.2f} over {args.episodes} episodes, "
              f"mean system return {res['system_return'].mean():.2f}, mean length {res['length'].float().mean():.1f}")
    print(f"rendered frame: {frame_path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="marl-manip", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="random-policy rollout of the default task; writes a frame")
    demo.add_argument("--episodes", type=int, default=20)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--out", default="runs/demo")
    demo.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
