"""``marl-manip``: train, evaluate, render, sweep, plot and demo, all with key=value arguments.

marl-manip train [key=value ...]            hydra overrides: algo=gt_rl reward=rs2 seed=3
marl-manip eval checkpoint=PATH [episodes=100] [env.dynamics=dynamic ...]
marl-manip render checkpoint=PATH out=FILE [seed=0] [env.KEY=VALUE ...]
marl-manip export checkpoint=PATH [out=FILE]
marl-manip convert-checkpoint path=PATH [out=FILE]
marl-manip sweep [config=default] [parallel=2 seeds=[0,1] ...]
marl-manip plot RUNS_DIR [out_dir=DIR]
marl-manip demo [episodes=20] [seed=0] [out=runs/demo]

``marl-manip VERB --help`` lists the keys a verb accepts, with their defaults. ``checkpoint`` may be
a run directory (its ``checkpoint.pt``) or a policy written by ``export``; ``eval`` and ``render``
take ``env.KEY=VALUE`` and ``reward.KEY=VALUE`` overrides of the checkpoint's saved config. Loading
a checkpoint runs no code from it (weights-only). A user's mistake (an unknown key,
a bad value, a missing or unreadable checkpoint, a run directory that cannot be written, a bad
argument) prints one line on stderr and exits with status 2; ``--traceback`` (or
``MARL_MANIP_TRACEBACK=1``) shows the traceback instead. A training run stopped by an error (a
collector past ``collector.max_restarts``, a non-finite loss, an exception in a loss or the env)
checkpoints first, then prints one line naming the cause, the checkpoint and ``resume=true``; it
exits with status 2 when the cause is in the config or data (a non-finite loss, a run directory
that cannot be written), 1 otherwise.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import os
import sys
import typing
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["EXIT_FAILURE", "EXIT_USAGE", "TRACEBACK_ENV", "UsageError", "main", "user_error"]

EXIT_USAGE = 2  # a user's mistake (the status argparse uses for a bad command line)
EXIT_FAILURE = 1  # a run stopped by something else (a lost cluster, a bug), after its checkpoint
TRACEBACK_ENV = "MARL_MANIP_TRACEBACK"
GROUPS = ("algo", "env", "reward", "collector", "logger")  # TrainConfig's hydra groups


class UsageError(ValueError):
    """A command line the CLI cannot run (one-line message naming the argument and what was
    expected)."""


def user_error(exc: BaseException) -> str | None:
    """The one-line message for an error caused by the user's input (config, checkpoint, files,
    arguments), or ``None`` for anything else (a bug: it keeps its traceback)."""
    from marl_manip.trainers.config import ConfigError

    if isinstance(exc, ConfigError | UsageError):
        return _one_line(str(exc))
    if "marl_manip.trainers.checkpoint" in sys.modules:  # loaded (torch) only if one was read
        from marl_manip.trainers.checkpoint import CheckpointError

        if isinstance(exc, CheckpointError):
            return _one_line(str(exc))
    if isinstance(exc, OSError) and (
        exc.filename is not None or isinstance(exc, FileNotFoundError)
    ):
        if exc.filename is None:  # raised with a message of ours, e.g. "no checkpoint at ..."
            return _one_line(str(exc))
        return f"{exc.strerror or type(exc).__name__}: {str(exc.filename)!r}"
    return None


def _failure_status(exc: BaseException) -> int:
    """The exit status of a run stopped by :class:`~marl_manip.trainers.fatal.TrainingFailed`."""
    from marl_manip.trainers.fatal import NonFiniteLossError

    cause = exc.__cause__
    users = isinstance(cause, NonFiniteLossError) or (cause is not None and user_error(cause))
    return EXIT_USAGE if users else EXIT_FAILURE


def _one_line(message: str) -> str:
    return " ".join(message.split()) or "error"


# ------------------------------------------------------------------------------------ key=value
def _cli_type(hint: Any) -> Any:
    """The OmegaConf type of a keyword argument: paths are strings, ``X | None`` stays optional."""
    args = typing.get_args(hint)
    if not args:
        return str if hint is Path else hint
    kinds = {str if a is Path else a for a in args if a is not type(None)}
    (kind,) = kinds
    return typing.Optional[kind] if type(None) in args else kind  # noqa: UP045 (OmegaConf type)


def _schema(function: Callable) -> type:
    """A dataclass of ``function``'s keyword arguments (its defaults; no default = required),
    ``overrides`` left out."""
    hints = typing.get_type_hints(function)
    fields = [
        (
            name,
            _cli_type(hints[name]),
            dataclasses.field(
                default=dataclasses.MISSING if p.default is inspect.Parameter.empty else p.default
            ),
        )
        for name, p in inspect.signature(function).parameters.items()
        if name != "overrides"
    ]
    fields.sort(key=lambda f: f[2].default is not dataclasses.MISSING)  # required ones first
    return dataclasses.make_dataclass(f"{function.__name__}_arguments", fields)


def parse_key_values(
    function: Callable, pairs: list[str], groups: tuple[str, ...] = (), positional: bool = False
) -> dict[str, Any]:
    """Keyword arguments of ``function`` from ``key=value`` strings, typed and checked against its
    signature (values in hydra's syntax: ``5``, ``null``, ``[0,1]``). With ``groups``, the dotted
    pairs (``env.dynamics=dynamic``) are collected, unparsed, under ``"overrides"`` for ``function``
    to check; with ``positional`` the first pair may be a bare value of the first argument.

    Raises:
        ConfigError: an unknown key, a value of the wrong type, a missing required key.
        UsageError: an argument that is not ``key=value``.
    """
    from omegaconf import OmegaConf
    from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

    from marl_manip.trainers.config import ConfigError, config_error

    schema = _schema(function)
    keys, overrides = [], []
    for i, pair in enumerate(pairs):
        key, sep, _ = pair.partition("=")
        if not sep and positional and i == 0:
            key = dataclasses.fields(schema)[0].name
            pair = f"{key}={pair}"
        elif not sep:
            raise UsageError(f"cannot parse argument {pair!r}; expected key=value")
        (overrides if groups and "." in key else keys).append(pair)
    try:
        parsed = OmegaConf.to_object(
            OmegaConf.merge(OmegaConf.structured(schema), OmegaConf.from_dotlist(keys))
        )
    except OmegaConfBaseException as exc:
        error = config_error(exc)
        if groups and isinstance(exc, ConfigKeyError):
            error = ConfigError(f"{error}, or {', '.join(f'{g}.KEY' for g in groups)}")
        raise error from exc
    out = {f.name: getattr(parsed, f.name) for f in dataclasses.fields(schema)}
    if groups:
        out["overrides"] = overrides
    return out


def _keys_help(function: Callable, groups: tuple[str, ...] = (), positional: bool = False) -> str:
    lines = ["keys (type = default):"]
    for i, f in enumerate(dataclasses.fields(_schema(function))):
        default = "(required)" if f.default is dataclasses.MISSING else f"= {f.default!r}"
        bare = " (or bare, as the first argument)" if positional and i == 0 else ""
        lines.append(f"  {f.name}: {_type_name(f.type)} {default}{bare}")
    if groups:
        from marl_manip.trainers.config import TrainConfig

        lines.append("overrides of the checkpoint's saved config (default: its values):")
        for group in groups:
            node = {f.name: f for f in dataclasses.fields(TrainConfig)}[group].type
            names = [f.name for f in dataclasses.fields(_config_class(node))]
            lines.append(f"  {group}.KEY=VALUE, KEY one of: {', '.join(names)}")
    return "\n".join(lines)


def _type_name(kind: Any) -> str:
    args = typing.get_args(kind)
    if kind is type(None):
        return "None"
    return " | ".join(_type_name(a) for a in args) if args else getattr(kind, "__name__", str(kind))


def _config_class(name: str) -> type:
    from marl_manip.trainers import config

    return getattr(config, name)


def _train_help(pairs: list[str]) -> str:
    from marl_manip.trainers.config import TrainConfig, group_options
    from marl_manip.trainers.resume import RESUMABLE, load_train_config

    cfg = load_train_config(pairs)
    lines = ["group options (each over the defaults of marl_manip/trainers/config.py):"]
    lines += [f"  {g}={'|'.join(group_options(g))}" for g in GROUPS]
    given = f" with {' '.join(pairs)}" if pairs else ""
    lines.append(f"keys (type = the value this run would use{given}):")
    for f in dataclasses.fields(TrainConfig):
        if f.name in GROUPS or f.name == "replay":
            node = getattr(cfg, f.name)
            for sub in dataclasses.fields(node):
                value = getattr(node, sub.name)
                lines.append(f"  {f.name}.{sub.name}: {_annotation(sub.type)} = {value!r}")
        else:
            lines.append(f"  {f.name}: {_annotation(f.type)} = {getattr(cfg, f.name)!r}")
    lines.append("env.name is the env option's name (env=OPTION), not a setting of its own.")
    lines.append(
        "resume=true continues run_dir as saved in its config.json; of the keys above a resumed "
        f"run may change only: {RESUMABLE}"
    )
    return "\n".join(lines)


def _annotation(kind: Any) -> str:
    """A dataclass field's annotation as written (``str``, ``list[float] | None``)."""
    return kind if isinstance(kind, str) else kind.__name__ if isinstance(kind, type) else str(kind)


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


# ------------------------------------------------------------------------------------ verbs
def _train(pairs: list[str]) -> int:
    from marl_manip.trainers.resume import load_train_config

    cfg = load_train_config(pairs)  # before the heavy imports: a config mistake is reported at once
    from marl_manip.trainers.train import train

    run_dir = Path(cfg.run_dir)
    try:
        summary = train(cfg)
    except OSError as exc:
        if exc.filename is None or not _related(Path(exc.filename), run_dir):
            raise
        raise UsageError(
            f"cannot write the run directory run_dir={cfg.run_dir!r} ({exc.strerror}: "
            f"{str(exc.filename)!r}); expected a folder that can be created and written"
        ) from exc
    from marl_manip.trainers.plotting import plot_runs  # matplotlib: after the run, not before it

    plots = plot_runs(run_dir)
    if summary["init_from"]:
        print(f"init_from:  {summary['init_from']} (network + target weights; the rest fresh)")
    print(f"logs:       {run_dir}/episodes.csv, {run_dir}/eval.csv (wandb: {run_dir}/wandb)")
    print(f"plots:      {', '.join(str(p) for p in plots.values())}")
    print(
        f"checkpoint: {summary['checkpoint']}"
        + (f" (best: {summary['best_checkpoint']})" if summary["best_checkpoint"] else "")
        + (f"\nvideo:      {summary['video']}" if summary["video"] else "")
    )
    state = "interrupted (resume with resume=true)" if summary["interrupted"] else "done"
    rounded = (
        f" (episodes={cfg.episodes} rounded up to whole collector batches of "
        f"{cfg.collector.frames_per_batch} frames)"
        if summary["episodes"] > cfg.episodes
        else ""
    )
    success = summary["final_success"]
    best = (
        f" (best {summary['best_success']:.2f} at episode {summary['best_episode']})"
        if summary["best_success"] is not None
        else ""
    )
    print(
        f"{state}: {cfg.algo.name} {cfg.reward.name} seed {cfg.seed}: {summary['episodes']} "
        f"episodes{rounded}, {summary['frames']} frames, {summary['updates']} updates, greedy "
        f"success ratio {'(not evaluated)' if success is None else f'{success:.2f}'}{best}, "
        f"{summary['wall_clock_s']:.0f} s"
    )
    return 130 if summary["interrupted"] else 0


def _related(path: Path, run_dir: Path) -> bool:
    """``path`` is the run directory, inside it, or one of the folders it would be created in."""
    path, run_dir = path.absolute(), run_dir.absolute()
    return path.is_relative_to(run_dir) or run_dir.is_relative_to(path)


def _sweep(pairs: list[str]) -> int:
    from marl_manip.trainers.plotting import plot_runs
    from marl_manip.trainers.sweep import load_sweep, run_sweep

    names = [p for p in pairs if p.startswith("config=")]
    name = names[-1].partition("=")[2] if names else "default"
    cfg = load_sweep(name, [p for p in pairs if not p.startswith("config=")])
    results = run_sweep(cfg)
    failed = [r for r in results if r["returncode"] != 0]
    plots = plot_runs(cfg.runs_dir)
    print(
        f"sweep {name}: {len(results)} runs started, {len(failed)} failed; plots: "
        f"{', '.join(str(p) for p in plots.values())}"
    )
    return 1 if failed else 0


def _sweep_help() -> str:
    from marl_manip.trainers.config import group_options
    from marl_manip.trainers.sweep import SweepConfig

    lines = ["keys (type = default):", f"  config: {'|'.join(group_options('sweep'))} = 'default'"]
    for f in dataclasses.fields(SweepConfig):
        if dataclasses.is_dataclass(_default(f)):
            lines += [
                f"  {f.name}.{sub.name}: {sub.type} = {_default(sub)!r}"
                for sub in dataclasses.fields(_default(f))
            ]
        else:
            lines.append(f"  {f.name}: {f.type} = {_default(f)!r}")
    return "\n".join(lines)


def demo(episodes: int = 20, seed: int = 0, out: str = "runs/demo") -> None:
    """Random policy vs the scripted oracle on the default task; writes one rendered frame."""
    import imageio.v2 as imageio

    from marl_manip.envs import CooperativeCarryEnv, JacobianOracle, episode_outcomes

    env = CooperativeCarryEnv(num_envs=episodes, seed=seed)
    random = episode_outcomes(env)
    oracle = episode_outcomes(env, JacobianOracle(env))
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    frame_path = folder / "carry_frame.png"
    imageio.imwrite(frame_path, env.render(0))
    print(
        f"task: {env.n_agents} x {env.config.robot}, {env.config.dynamics}, reward "
        f"{env.config.reward}, {env.num_actions} actions per agent"
    )
    for name, res in (("random policy", random), ("scripted oracle", oracle)):
        print(
            f"{name:>16}: success ratio {res['success'].float().mean():.2f} over {episodes} "
            f"episodes, mean system return {res['system_return'].mean():.2f}, mean length "
            f"{res['length'].float().mean():.1f}"
        )
    print(f"rendered frame: {frame_path}")


def _evaluate_checkpoint() -> Callable:
    from marl_manip.trainers.evaluate import evaluate_checkpoint

    return evaluate_checkpoint


def _render_checkpoint() -> Callable:
    from marl_manip.trainers.evaluate import render_checkpoint

    return render_checkpoint


def _export_policy() -> Callable:
    from marl_manip.trainers.evaluate import export_policy

    return export_policy


def _convert_checkpoint() -> Callable:
    from marl_manip.trainers.checkpoint import convert_checkpoint

    return convert_checkpoint


def _plot_runs() -> Callable:
    from marl_manip.trainers.plotting import plot_runs

    return plot_runs


@dataclasses.dataclass(frozen=True)
class _KeyVerb:
    """A verb whose keys are a function's keyword arguments."""

    help: str
    function: Callable[[], Callable]  # imports and returns it (imports stay lazy for --help)
    show: Callable[[Any], None]  # prints its result
    groups: tuple[str, ...] = ()  # config groups passed through as GROUP.KEY=VALUE overrides
    positional: bool = False  # the first key may be given bare

    def __call__(self, pairs: list[str]) -> int:
        function = self.function()
        self.show(function(**parse_key_values(function, pairs, self.groups, self.positional)))
        return 0

    def keys_help(self) -> str:
        return _keys_help(self.function(), self.groups, self.positional)


KEY_VERBS = {
    "eval": _KeyVerb(
        "greedy success ratio of a checkpoint (or run directory), optionally in another env",
        _evaluate_checkpoint,
        lambda result: print(json.dumps(result, indent=2)),
        groups=("env", "reward"),
        positional=True,
    ),
    "render": _KeyVerb(
        "video of a checkpoint's greedy policy (.mp4 or .gif)",
        _render_checkpoint,
        print,
        groups=("env", "reward"),
        positional=True,
    ),
    "export": _KeyVerb(
        "a checkpoint's policy for sharing: weights and config, without the replay",
        _export_policy,
        print,
        positional=True,
    ),
    "convert-checkpoint": _KeyVerb(
        "rewrite a checkpoint of the earlier (pickled) format in the current one",
        _convert_checkpoint,
        lambda paths: print("\n".join(str(p) for p in paths)),
        positional=True,
    ),
    "plot": _KeyVerb(
        "Figure 2 and Figure 3 (PNG) from the runs under RUNS_DIR",
        _plot_runs,
        lambda paths: print("\n".join(str(p) for p in paths.values())),
        positional=True,
    ),
    "demo": _KeyVerb(
        "random policy vs scripted oracle on the default task; writes a frame",
        lambda: demo,
        lambda result: None,
    ),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> typing.NoReturn:
        raise UsageError(f"{message} (see marl-manip --help)")


def _parser(pairs: list[str] = ()) -> argparse.ArgumentParser:
    """The command line's parser; ``pairs``: the verb's ``key=value`` arguments, for its --help
    (``marl-manip train algo=gt_rl --help`` shows that run's values)."""
    parser = _Parser(
        prog="marl-manip",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n", 1)[1],
    )
    parser.add_argument(
        "--traceback", action="store_true", help=f"show tracebacks (or {TRACEBACK_ENV}=1)"
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    verbs = {
        "train": (
            "train one run (hydra overrides: algo=gt_rl reward=rs2 seed=3)",
            lambda: _train_help(list(pairs)),
        ),
        **{name: (verb.help, verb.keys_help) for name, verb in KEY_VERBS.items()},
        "sweep": ("algo x reward x seeds, one run directory each (resumable)", _sweep_help),
    }
    for name, (summary, keys_help) in verbs.items():
        p = sub.add_parser(
            name,
            help=summary,
            description=summary,
            formatter_class=argparse.RawDescriptionHelpFormatter,
            add_help=False,
        )
        p.add_argument("-h", "--help", action=_KeysHelp, keys_help=keys_help)
        p.add_argument("pairs", nargs="*", metavar="key=value")
    return parser


class _KeysHelp(argparse.Action):
    """``--help`` of a verb: its usage, then the keys it accepts (computed only when asked)."""

    def __init__(self, option_strings, dest, keys_help: Callable[[], str], **kwargs) -> None:
        super().__init__(option_strings, dest, nargs=0, help="list the keys this verb accepts")
        self.keys_help = keys_help

    def __call__(self, parser, namespace, values, option_string=None) -> typing.NoReturn:
        parser.epilog = self.keys_help()
        parser.print_help()
        parser.exit()


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Our own warnings (e.g. a checkpoint fallback) in one line; libraries' deprecation notices
    (meant for developers) hidden; other warnings as Python prints them. ``--traceback`` shows all
    of them as Python does."""
    if category.__module__.startswith("marl_manip"):
        print(f"marl-manip: warning: {_one_line(str(message))}", file=sys.stderr)
    elif not issubclass(category, DeprecationWarning | PendingDeprecationWarning | FutureWarning):
        # Formatted here rather than handed to the showwarning saved at import, which may be a
        # recorder's (pytest's, or an enclosing catch_warnings) and would swallow the warning.
        (file or sys.stderr).write(
            warnings.formatwarning(message, category, filename, lineno, line)
        )


def _headless_gl() -> None:
    """Offscreen rendering without a display (``train``'s video, ``render``, ``demo``):
    ``MUJOCO_GL=egl`` unless the host set a backend.

    The command's choice, made before any verb imports mujoco and dm_control, which pick their
    OpenGL backend then (and, without one, try a display first and warn on a headless host); the
    library never sets it. mujoco sets ``PYOPENGL_PLATFORM`` to match when it is unset.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv: list[str] | None = None) -> int:
    _headless_gl()  # first: before any verb imports dm_control
    argv = list(sys.argv[1:] if argv is None else argv)
    show_traceback = "--traceback" in argv or os.environ.get(TRACEBACK_ENV, "") not in ("", "0")
    argv = [a for a in argv if a != "--traceback"]
    with warnings.catch_warnings():
        if not show_traceback:
            warnings.showwarning = _show_warning
        try:
            pairs = [a for a in argv[1:] if not a.startswith("-")]
            args, unknown = _parser(pairs).parse_known_args(argv)
            if unknown:  # e.g. --episodes 5: flags are not our grammar
                raise UsageError(
                    f"unknown option {unknown[0]!r}; marl-manip {args.command} takes key=value "
                    f"arguments (see marl-manip {args.command} --help)"
                )
            verb = {"train": _train, "sweep": _sweep, **KEY_VERBS}[args.command]
            return verb(args.pairs)
        except Exception as exc:
            from marl_manip.trainers.fatal import TrainingFailed

            line, status = user_error(exc), EXIT_USAGE
            if isinstance(exc, TrainingFailed):  # checkpointed: the message says how to resume
                line, status = _one_line(str(exc)), _failure_status(exc)
            if line is None or show_traceback:
                raise
            verb = f" {argv[0]}" if argv and not argv[0].startswith("-") else ""
            print(f"marl-manip{verb}: error: {line}", file=sys.stderr)
            return status


if __name__ == "__main__":
    sys.exit(main())
