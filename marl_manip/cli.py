"""``marl-manip``: train, evaluate, sweep, plot and render.

marl-manip train [key=value ...]                 e.g. algo=gt_rl reward=rs2 seed=3 (hydra overrides)
marl-manip eval checkpoint=PATH [episodes=100] [video=out.mp4]
marl-manip sweep [--config-name default] [key=value ...]
marl-manip plot RUNS_DIR [--out DIR]
marl-manip render checkpoint=PATH out=out.mp4
marl-manip demo                                  random policy vs scripted oracle, one frame
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main"]


def _key_values(pairs: list[str], allowed: dict[str, type], required: tuple[str, ...] = ()) -> dict:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"expected key=value, got {pair!r}")
        if key not in allowed:
            raise SystemExit(f"unknown argument {key!r}; expected one of {sorted(allowed)}")
        out[key] = allowed[key](value)
    missing = [k for k in required if k not in out]
    if missing:
        raise SystemExit(f"missing required argument(s): {', '.join(f'{k}=...' for k in missing)}")
    return out


def _train(args) -> int:
    from marl_manip.trainers.config import load_config
    from marl_manip.trainers.plotting import plot_runs
    from marl_manip.trainers.train import train

    cfg = load_config(args.overrides)
    summary = train(cfg)
    run_dir = Path(summary["run_dir"])
    plots = plot_runs(run_dir)
    print(f"logs:       {run_dir}/episodes.csv, {run_dir}/eval.csv (wandb: {run_dir}/wandb)")
    print(f"plots:      {', '.join(str(p) for p in plots.values())}")
    print(
        f"checkpoint: {summary['checkpoint']}"
        + (f"\nvideo:      {summary['video']}" if summary["video"] else "")
    )
    state = "interrupted (resume with resume=true)" if summary["interrupted"] else "done"
    print(
        f"{state}: {cfg.algo.name} {cfg.reward.name} seed {cfg.seed}: "
        f"{summary['episodes']} episodes, "
        f"{summary['frames']} frames, {summary['updates']} updates, greedy success ratio "
        f"{summary['final_success']:.2f}, {summary['wall_clock_s']:.0f} s"
    )
    return 130 if summary["interrupted"] else 0


def _eval(args) -> int:
    from marl_manip.trainers.evaluate import evaluate_checkpoint

    kw = _key_values(
        args.pairs,
        {"checkpoint": str, "episodes": int, "video": str, "seed": int},
        required=("checkpoint",),
    )
    print(json.dumps(evaluate_checkpoint(kw.pop("checkpoint"), **kw), indent=2))
    return 0


def _render(args) -> int:
    from marl_manip.trainers.evaluate import render_checkpoint

    kw = _key_values(
        args.pairs, {"checkpoint": str, "out": str, "seed": int}, required=("checkpoint", "out")
    )
    print(render_checkpoint(kw["checkpoint"], kw["out"], seed=kw.get("seed", 0)))
    return 0


def _sweep(args) -> int:
    from marl_manip.trainers.plotting import plot_runs
    from marl_manip.trainers.sweep import load_sweep, run_sweep

    cfg = load_sweep(args.config_name, args.overrides)
    results = run_sweep(cfg)
    failed = [r for r in results if r["returncode"] != 0]
    plots = plot_runs(cfg.runs_dir)
    print(
        f"sweep {args.config_name}: {len(results)} runs started, {len(failed)} failed; plots: "
        f"{', '.join(str(p) for p in plots.values())}"
    )
    return 1 if failed else 0


def _plot(args) -> int:
    from marl_manip.trainers.plotting import plot_runs

    for path in plot_runs(args.runs_dir, args.out).values():
        print(path)
    return 0


def _demo(args) -> int:
    import imageio.v2 as imageio

    from marl_manip.envs import CooperativeCarryEnv, JacobianOracle, episode_outcomes

    env = CooperativeCarryEnv(num_envs=args.episodes, seed=args.seed)
    random = episode_outcomes(env)
    oracle = episode_outcomes(env, JacobianOracle(env))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    frame_path = out / "carry_frame.png"
    imageio.imwrite(frame_path, env.render(0))
    print(
        f"task: {env.n_agents} x {env.config.robot}, {env.config.dynamics}, "
        f"reward {env.config.reward}, "
        f"{env.num_actions} actions per agent"
    )
    for name, res in (("random policy", random), ("scripted oracle", oracle)):
        print(
            f"{name:>16}: success ratio {res['success'].float().mean():.2f} "
            f"over {args.episodes} episodes, "
            f"mean system return {res['system_return'].mean():.2f}, "
            f"mean length {res['length'].float().mean():.1f}"
        )
    print(f"rendered frame: {frame_path}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="marl-manip",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__,
    )
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser(
        "train", help="train one run (hydra overrides: algo=gt_rl reward=rs2 seed=3)"
    )
    p.add_argument("overrides", nargs="*")
    p.set_defaults(func=_train)
    p = sub.add_parser(
        "eval", help="greedy success ratio of a checkpoint: checkpoint=PATH [episodes=N]"
    )
    p.add_argument("pairs", nargs="*")
    p.set_defaults(func=_eval)
    p = sub.add_parser(
        "render", help="video of a checkpoint's greedy policy: checkpoint=PATH out=FILE"
    )
    p.add_argument("pairs", nargs="*")
    p.set_defaults(func=_render)
    p = sub.add_parser("sweep", help="algo x reward x seeds, one run directory each")
    p.add_argument("--config-name", default="default")
    p.add_argument("overrides", nargs="*")
    p.set_defaults(func=_sweep)
    p = sub.add_parser("plot", help="Figure 2 and Figure 3 (PNG) from the runs under RUNS_DIR")
    p.add_argument("runs_dir")
    p.add_argument("--out", default=None)
    p.set_defaults(func=_plot)
    p = sub.add_parser(
        "demo", help="random policy vs scripted oracle on the default task; writes a frame"
    )
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/demo")
    p.set_defaults(func=_demo)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
