"""The training loop, top to bottom: collect, store, update, sync targets, anneal, log, evaluate,
checkpoint.

``train(cfg)`` runs one :class:`~marl_manip.trainers.config.TrainConfig`;
``marl-manip train key=value ...`` is its command line. Episodes are the paper's unit: the budget is
``cfg.episodes`` finished training episodes, evaluations and checkpoints are every K episodes, and
everything is logged against frames and episodes. The run's ``summary.json`` holds what
:func:`train` returns, with the wall-clock seconds this process spent in each phase
(:data:`~marl_manip.trainers.timing.PHASES`) under ``timing``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import random
import resource
import signal
import time
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.collectors import BaseCollector
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule
from tqdm import tqdm

from marl_manip.collectors import (
    CollectorFailure,
    FaultTolerantCollector,
    make_collector,
    make_replay_buffer,
)
from marl_manip.envs import CooperativeCarryEnv, episode_outcomes, record_rollout
from marl_manip.trainers.algorithms import (
    Algorithm,
    build_algorithm,
    learning_rate,
    make_optimizer,
)
from marl_manip.trainers.checkpoint import (
    CHECKPOINT_NAME,
    load_checkpoint,
    load_resume_checkpoint,
    remove_partial_writes,
    restore_collection,
    restore_learner,
    save_checkpoint,
    save_run,
    set_rng_state,
)
from marl_manip.trainers.config import TrainConfig
from marl_manip.trainers.evaluate import BEST_NAME, policy_state
from marl_manip.trainers.fatal import NonFiniteLossError, checkpoint_before_stop
from marl_manip.trainers.gradients import clip_grad_norm_
from marl_manip.trainers.resume import CONFIG_NAME, check_resume
from marl_manip.trainers.run_logger import RunLogger, read_csv
from marl_manip.trainers.timing import PhaseTimer
from marl_manip.trainers.weights import init_weights

__all__ = ["train", "BatchInfo", "EpisodeTracker", "TrainingJob"]

_COUNTERS = ("frames", "episodes", "updates", "batches")


@dataclasses.dataclass(frozen=True)
class BatchInfo:
    """What :func:`train`'s ``on_batch`` callback sees after each collected batch's updates.

    Attributes:
        counters: the run's counters so far (``frames``, ``episodes``, ``updates``, ``batches``),
            a copy.
        loss: the loss module (online and target parameters).
        policy: the acting policy (greedy under ``ExplorationType.DETERMINISTIC``).
        replay: the replay buffer, this batch included.
        epsilon: the exploration rate the next batch is collected with.
        learning_rate: the learning rate of the next batch's updates.
    """

    counters: dict[str, int]
    loss: LossModule
    policy: TensorDictSequential
    replay: TensorDictReplayBuffer
    epsilon: float
    learning_rate: float


class EpisodeTracker:
    """Accumulates per-env returns across collector batches and emits one row per finished episode.

    ``update(batch)`` takes a collector batch ``[..., T]`` (time last) and returns the rows of the
    episodes that ended in it, in time order.
    """

    def __init__(self) -> None:
        self._ret = self._len = self._agent = None

    def state_dict(self) -> dict:
        """The returns and lengths of the episodes still running (for a checkpoint)."""
        return {"ret": self._ret, "len": self._len, "agent": self._agent}

    def load_state_dict(self, state: dict) -> None:
        self._ret, self._len, self._agent = state["ret"], state["len"], state["agent"]

    def reset(self) -> int:
        """Forget the episodes still running (their envs are gone); returns how many there were."""
        running = 0 if self._len is None else int((self._len > 0).sum())
        self._ret = self._len = self._agent = None
        return running

    def update(self, batch: TensorDictBase, episode: int, frames: int) -> list[dict]:
        batch = batch.reshape(-1, batch.shape[-1])  # [E, T]
        nxt = batch["next"]
        system = nxt["system_reward"][..., 0].double()  # [E, T]
        agents = nxt["agents", "reward"][..., 0].double()  # [E, T, N]
        done = nxt["done"][..., 0]
        success = nxt["success"][..., 0]
        if self._ret is None or self._ret.shape[0] != batch.shape[0]:
            self._ret = torch.zeros(batch.shape[0], dtype=torch.float64)
            self._len = torch.zeros(batch.shape[0], dtype=torch.int64)
            self._agent = torch.zeros(batch.shape[0], agents.shape[-1], dtype=torch.float64)
        rows = []
        for t in range(batch.shape[1]):
            self._ret += system[:, t]
            self._len += 1
            self._agent += agents[:, t]
            for e in torch.nonzero(done[:, t]).flatten().tolist():
                episode += 1
                length = int(self._len[e])
                row = {
                    "episode": episode,
                    "frames": frames + (t + 1) * batch.shape[0],
                    "system_return": float(self._ret[e]),
                    "mean_system_reward": float(self._ret[e]) / length,
                    "success": int(success[e, t]),
                    "length": length,
                }
                row.update({f"return_agent{k}": float(v) for k, v in enumerate(self._agent[e])})
                rows.append(row)
                self._ret[e], self._len[e] = 0.0, 0
                self._agent[e] = 0.0
        return rows


class _StopRequest:
    """Signal handler: the first signal asks for a clean stop, a second one interrupts at once."""

    def __init__(self) -> None:
        self.requested = False

    def handler(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def _loss_metrics(outputs: list[TensorDictBase]) -> dict[str, float]:
    """Mean over the batch's updates of every scalar the loss reported, under ``losses/`` or
    ``nash/``."""
    metrics: dict[str, float] = {}
    for key in outputs[0].keys(True, True):
        values = torch.stack([o.get(key).detach().float() for o in outputs])  # [U, ...]
        key = (key,) if isinstance(key, str) else key
        prefix = "nash" if key[0] == "nash" else "losses"
        name = "/".join(key[1:] if key[0] == "nash" else key)
        if values[0].numel() == 1:
            metrics[f"{prefix}/{name}"] = float(
                values.max() if name.endswith("max") else values.mean()
            )
        else:  # per-agent entries, e.g. ("agents", "loss") [N]
            for k, v in enumerate(values.mean(0).flatten()):
                metrics[f"{prefix}/{name}_agent{k}"] = float(v)
    return metrics


def _progress(recent_success: deque[int], last_eval: dict | None, fps: float | None = None) -> dict:
    """The progress bar's postfix: what has been measured so far, and nothing before it (the success
    rate of the last 100 training episodes, the last evaluation and the episode it was at)."""
    postfix = {}
    if recent_success:
        postfix["success"] = f"{np.mean(recent_success):.2f}"
    if last_eval is not None:
        postfix["eval"] = f"{last_eval['success_ratio']:.2f} (ep {int(last_eval['episode'])})"
    if fps is not None:
        postfix["fps"] = f"{fps:.0f}"
    return postfix


@dataclasses.dataclass
class TrainingJob:
    """What :func:`train` builds before its first batch, and the loop reads and advances.

    ``counters`` are frames, episodes, updates and batches so far; ``collector`` is the first
    collector (the one a checkpoint's episodes in progress are read from and restored into),
    ``batches`` the fault-tolerant stream of its batches; ``best`` is the best evaluation so far
    (whose policy is ``best.pt``); ``saved_at`` is the batch of the latest checkpoint.
    """

    cfg: TrainConfig
    run_dir: Path
    counters: dict[str, int]
    alg: Algorithm
    optimizer: torch.optim.Optimizer
    parameters: list[torch.nn.Parameter]  # walked once, not at every gradient clip
    buffer: TensorDictReplayBuffer
    acting_only: list  # what the policy writes only for acting, kept out of the replay buffer
    eval_env: CooperativeCarryEnv
    logger: RunLogger
    collector: BaseCollector
    batches: FaultTolerantCollector
    tracker: EpisodeTracker
    dropped: list[int]  # episodes in flight on a lost collector, per restart
    best: dict | None
    saved_at: int
    prior_wall: float  # the wall-clock seconds of the run before it was resumed
    start: float = 0.0  # the loop's first perf_counter

    @property
    def checkpoint_path(self) -> Path:
        return self.run_dir / CHECKPOINT_NAME

    @property
    def exact_resume(self) -> bool:
        """Whether checkpoints hold the episodes in progress (the sync collector's)."""
        return self.cfg.collector.kind == "sync"

    def wall_clock(self) -> float:
        return self.prior_wall + time.perf_counter() - self.start


def train(cfg: TrainConfig, on_batch: Callable[[BatchInfo], None] | None = None) -> dict:
    """Run one training job; returns a summary (episodes, frames, final success ratio, paths, and
    the wall-clock seconds per phase of this process under ``timing``).

    ``on_batch``, if given, is called with a :class:`BatchInfo` after each collected batch's
    updates, its epsilon and learning-rate steps, before the batch is logged and any evaluation or
    checkpoint. It is meant to observe (a diagnosis, a probe): the run goes on from the learner
    as the callback leaves it. Its time is in no phase.
    """
    timer = PhaseTimer()
    with timer("start_up"):
        torch.set_num_threads(cfg.torch_threads)
        # The latest checkpoint, or the previous one if the latest is corrupt (a one-line warning),
        # checked against cfg before anything in the run directory is written.
        ckpt = load_resume_checkpoint(Path(cfg.run_dir) / CHECKPOINT_NAME) if cfg.resume else None
        if ckpt is not None:
            check_resume(cfg, ckpt["config"])
        job = _set_up(cfg, ckpt)
        counters = job.counters
    with timer("evaluation"):
        last_eval = _last_evaluation(job.run_dir) if ckpt else _evaluate(job)
    next_eval = _next_multiple(counters["episodes"], cfg.eval_every_episodes)
    next_ckpt = _next_multiple(counters["episodes"], cfg.checkpoint_every_episodes)
    recent_success: deque[int] = deque(maxlen=100)
    bar = tqdm(
        total=cfg.episodes,
        initial=min(counters["episodes"], cfg.episodes),
        unit="ep",
        disable=not cfg.progress,
        dynamic_ncols=True,
        postfix=_progress(recent_success, last_eval),
    )
    job.start, start_frames = time.perf_counter(), counters["frames"]
    if ckpt:  # last, so that nothing set up above draws from the restored streams
        set_rng_state(ckpt["rng"])
    torn = True  # until the loop ends between batches; a second Ctrl-C mid-batch leaves it torn
    # Ctrl-C / SIGTERM ask the loop to stop at the end of the current batch (never mid-checkpoint);
    # a second Ctrl-C interrupts at once.
    with _stop_requests() as stop, bar:
        try:
            stream = iter(job.batches)
            while counters["episodes"] < cfg.episodes:  # a finished run resumes as is
                with timer("collection"):
                    batch = next(stream, None)
                    if batch is None:  # a collector with a frame budget of its own ran out
                        break
                    rows = _count_episodes(job, batch)
                with timer("logging"):
                    job.logger.log_episodes(rows)
                    recent_success.extend(r["success"] for r in rows)
                with timer("learner"):
                    outputs, lr = _learn(job, batch)
                if on_batch is not None:
                    eps = float(job.alg.exploration.eps)
                    info = BatchInfo(
                        dict(counters), job.alg.loss, job.alg.policy, job.buffer, eps, lr
                    )
                    on_batch(info)
                with timer("logging"):
                    fps = (counters["frames"] - start_frames) / (time.perf_counter() - job.start)
                    _log_batch(job, rows, outputs, lr, fps)
                if counters["episodes"] >= next_eval:  # every K episodes (Figure 3's data)
                    with timer("evaluation"):
                        last_eval = _evaluate(job)
                    next_eval = _next_multiple(counters["episodes"], cfg.eval_every_episodes)
                if counters["episodes"] >= next_ckpt:
                    with timer("checkpoint"):
                        save_run(job)
                    next_ckpt = _next_multiple(counters["episodes"], cfg.checkpoint_every_episodes)
                with timer("logging"):
                    bar.update(min(counters["episodes"], cfg.episodes) - bar.n)
                    bar.set_postfix(_progress(recent_success, last_eval, fps))
                if stop.requested:
                    break
            torn = False
        except KeyboardInterrupt:
            pass
        except Exception as err:  # fatal: the learner state is saved first, then one line says why
            try:  # after a collector failure mid-batch, without the episodes in progress
                save = functools.partial(save_run, job, not isinstance(err, CollectorFailure))
                failure = checkpoint_before_stop(err, save, job.checkpoint_path)
            finally:
                job.batches.shutdown()
                job.logger.close()
                job.eval_env.close()
            raise failure from err
        except BaseException:
            job.batches.shutdown()
            raise
    interrupted = stop.requested

    # ---------------------------------------------------------------- wrap-up
    try:
        if not torn:  # else the last checkpoint stands
            changed = counters["batches"] != job.saved_at
            if not interrupted and (last_eval or {}).get("episode") != counters["episodes"]:
                with timer("evaluation"):
                    last_eval = _evaluate(job)
                changed = True
            if changed:  # an unchanged state is not written again over the previous checkpoint
                with timer("checkpoint"):  # before the collector shuts down: its episodes go too
                    save_run(job)
    finally:
        with timer("shut_down"):
            job.batches.shutdown()
            torch.set_num_threads(cfg.torch_threads)  # collectors may change it on shutdown
    with timer("logging"):
        video = _record_video(job) if cfg.logger.video and not interrupted else None
    with timer("shut_down"):
        job.logger.close()
        job.eval_env.close()
    summary = _summary(job, ckpt, last_eval, video, interrupted)
    summary["timing"] = timer.seconds()
    if not interrupted:
        (job.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _set_up(cfg: TrainConfig, ckpt: dict | None) -> TrainingJob:
    """Seed, prepare the run directory, and build the envs, algorithm, optimiser, replay buffer,
    logger and collector, restored from ``ckpt`` when it is not ``None``."""
    counters = dict(ckpt["counters"]) if ckpt else dict.fromkeys(_COUNTERS, 0)
    _seed_everything(cfg.seed)
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    remove_partial_writes(run_dir)
    (run_dir / CONFIG_NAME).write_text(json.dumps(dataclasses.asdict(cfg), indent=2))

    env_kwargs = cfg.carry_kwargs()
    make_env = functools.partial(CooperativeCarryEnv, num_envs=cfg.env.num_envs, **env_kwargs)

    def env_seed() -> int:  # seeds the training envs past the batches played so far
        return cfg.seed + 1_000_003 * counters["batches"]

    proto_env = make_env(seed=env_seed())
    eval_env = CooperativeCarryEnv(num_envs=cfg.eval_episodes, seed=cfg.seed + 99_991, **env_kwargs)
    alg = build_algorithm(cfg, proto_env)
    # What the policy writes only for acting (Q values, strategies) stays out of the replay buffer:
    # the loss recomputes it, and a joint Q is |A|^N floats per agent per frame.
    acting_only = [
        k
        for k in alg.policy.out_keys
        if k not in alg.loss.in_keys and k not in proto_env.action_keys
    ]
    optimizer = make_optimizer(alg.loss, cfg)
    buffer = make_replay_buffer(
        cfg.replay.capacity,
        cfg.algo.batch_size,
        storage=cfg.replay.storage,
        sampler=cfg.replay.sampler,
        alpha=cfg.replay.alpha,
        beta=cfg.replay.beta,
        scratch_dir=str(run_dir / "replay"),
        seed=cfg.seed,
    )
    if ckpt:
        restore_learner(ckpt, alg, optimizer, buffer, eval_env)
    elif cfg.init_from:  # network + target weights only; optimiser, replay, counters start fresh
        init_weights(alg.loss, load_checkpoint(cfg.init_from), cfg, origin=cfg.init_from)
        alg.sync_acting_network()
    logger = RunLogger(
        cfg,
        run_dir,
        proto_env.n_agents,
        resume_episode=counters["episodes"] if ckpt else None,
        wandb_run_id=ckpt.get("wandb_run_id") if ckpt else None,  # the same wandb run continues
    )

    def build_collector(init_random_frames: int) -> BaseCollector:
        """A collector acting with ``alg.policy``'s current weights, its envs seeded past the
        batches played so far (a rebuilt one plays fresh episodes)."""
        seed = env_seed()
        return make_collector(
            cfg.collector.kind,
            functools.partial(make_env, seed=seed),
            alg.policy,
            frames_per_batch=cfg.collector.frames_per_batch,
            num_workers=cfg.collector.num_workers,
            init_random_frames=init_random_frames,
            seed=seed,
            **cfg.collector.ray_kwargs(),
        )

    # The sync collector's episodes in progress are checkpointed (env, collector carrier, returns
    # so far), so a resumed run repeats the uninterrupted one bit for bit. Collectors in other
    # processes keep theirs out of reach: a resumed run continues with fresh episodes, seeded past
    # those played.
    restore_episodes = ckpt is not None and "collection" in ckpt and cfg.collector.kind == "sync"
    collector = build_collector(
        0 if ckpt and not restore_episodes else cfg.collector.init_random_frames
    )
    proto_env.close()
    tracker, dropped = EpisodeTracker(), []
    # A lost worker (multiprocess, Ray) is replaced by a rebuilt collector. The sync collector,
    # which exact resume reads, runs in this process: no worker to lose, never rebuilt.
    batches = FaultTolerantCollector(
        collector,
        lambda: build_collector(max(cfg.collector.init_random_frames - counters["frames"], 0)),
        max_restarts=cfg.collector.max_restarts,
        on_restart=lambda: dropped.append(tracker.reset()),
    )
    if restore_episodes:
        restore_collection(collector, tracker, ckpt["collection"])
    return TrainingJob(
        cfg=cfg,
        run_dir=run_dir,
        counters=counters,
        alg=alg,
        optimizer=optimizer,
        parameters=list(alg.loss.parameters()),
        buffer=buffer,
        acting_only=acting_only,
        eval_env=eval_env,
        logger=logger,
        collector=collector,
        batches=batches,
        tracker=tracker,
        dropped=dropped,
        # The best evaluation so far, whose policy is best.pt (as SB3's EvalCallback keeps it).
        best=dict(ckpt["best_eval"]) if ckpt and "best_eval" in ckpt else None,
        saved_at=counters["batches"] if ckpt else -1,
        prior_wall=ckpt.get("wall_clock_s", 0.0) if ckpt else 0.0,
    )


def _count_episodes(job: TrainingJob, batch: TensorDictBase) -> list[dict]:
    """Advance the counters by ``batch`` and return the rows of the episodes that ended in it
    (Figure 2's data)."""
    counters = job.counters
    rows = job.tracker.update(batch, counters["episodes"], counters["frames"])
    counters["frames"] += batch.numel()
    counters["batches"] += 1
    counters["episodes"] += len(rows)
    return rows


def _learn(job: TrainingJob, batch: TensorDictBase) -> tuple[list[TensorDictBase], float]:
    """Store ``batch``, then take ``utd`` gradient steps once the buffer can fill a minibatch;
    anneal epsilon and the learning rate, and hand the new weights to the collector. Returns the
    updates' loss outputs and the learning rate of the next batch."""
    cfg, alg, buffer, counters = job.cfg, job.alg, job.buffer, job.counters
    buffer.extend(batch.exclude(*job.acting_only).reshape(-1))
    outputs = []
    if len(buffer) >= max(cfg.algo.batch_size, cfg.collector.init_random_frames):
        for _ in range(cfg.algo.utd):
            sample = buffer.sample()
            loss_td = alg.loss(sample)
            if not torch.isfinite(loss_td["loss"]).all():  # before it reaches the weights
                raise NonFiniteLossError(
                    f"the loss is {float(loss_td['loss'].detach().sum())} at update "
                    f"{counters['updates'] + 1} (episode {counters['episodes']}); expected "
                    f"a finite loss: lower algo.lr, or check the rewards"
                )
            job.optimizer.zero_grad(set_to_none=True)
            loss_td["loss"].backward()
            clip_grad_norm_(job.parameters, cfg.algo.max_grad_norm)
            job.optimizer.step()
            alg.target_updater.step()  # hard copy every N updates, or Polyak averaging
            if cfg.replay.sampler == "prioritized":
                buffer.update_tensordict_priority(sample)
            outputs.append(loss_td.detach())
            counters["updates"] += 1
    alg.exploration.step(batch.numel())  # anneal epsilon by frames
    lr = learning_rate(cfg, counters["frames"])  # and the learning rate (constant by default)
    for group in job.optimizer.param_groups:
        group["lr"] = lr
    alg.sync_acting_network()  # algo.acting_network=target: the policy acts on the target
    job.batches.update_policy_weights_()
    return outputs, lr


def _log_batch(
    job: TrainingJob, rows: list[dict], outputs: list[TensorDictBase], lr: float, fps: float
) -> None:
    """Log the batch's ``charts/`` (epsilon, learning rate, speed, its episodes' means) and its
    updates' ``losses/`` and ``nash/`` scalars, every ``logger.log_every_batches`` batches."""
    counters = job.counters
    metrics = {
        "charts/epsilon": float(job.alg.exploration.eps),
        "charts/learning_rate": lr,
        "charts/fps": fps,
        "charts/episodes": counters["episodes"],
        "charts/updates": counters["updates"],
        "charts/collector_restarts": job.batches.restarts,
    }
    if rows:
        metrics.update(
            {
                "charts/episode_return": np.mean([r["system_return"] for r in rows]),
                "charts/episode_mean_system_reward": np.mean(
                    [r["mean_system_reward"] for r in rows]
                ),
                "charts/episode_success": np.mean([r["success"] for r in rows]),
                "charts/episode_length": np.mean([r["length"] for r in rows]),
            }
        )
        for key in rows[0]:
            if key.startswith("return_agent"):
                metrics[f"charts/episode_{key}"] = np.mean([r[key] for r in rows])
    if outputs:
        metrics.update(_loss_metrics(outputs))
    if counters["batches"] % job.cfg.logger.log_every_batches == 0:
        job.logger.log_scalars(metrics, step=counters["frames"])


def _evaluate(job: TrainingJob) -> dict:
    """Evaluate the greedy policy on the evaluation env, log it, and keep its policy as ``best.pt``
    when it is the best so far."""
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = episode_outcomes(job.eval_env, job.alg.greedy_policy)
    row = {
        "episode": job.counters["episodes"],
        "frames": job.counters["frames"],
        "success_ratio": float(out["success"].float().mean()),
        "system_return": float(out["system_return"].mean()),
    }
    job.logger.log_eval(row)
    if job.best is None or row["success_ratio"] > job.best["success_ratio"]:
        job.best = dict(row)
        weights = {
            "config": dataclasses.asdict(job.cfg),
            "counters": dict(job.counters),
            "loss": job.alg.loss.state_dict(),
            "policy": job.alg.policy.state_dict(),
        }
        best = {**policy_state(weights), "eval": job.best}
        save_checkpoint(best, job.run_dir / BEST_NAME, keep_previous=False)
    return row


def _last_evaluation(run_dir: Path) -> dict | None:
    """The last evaluation up to a resumed run's checkpoint (eval.csv is cut back to it), if any."""
    previous = read_csv(run_dir / "eval.csv")
    return previous[-1] if previous else None


def _next_multiple(episodes: int, every: int) -> int:
    """The first multiple of ``every`` after ``episodes``: when the next evaluation or checkpoint
    is due."""
    return (episodes // every + 1) * every


@contextlib.contextmanager
def _stop_requests() -> Iterator[_StopRequest]:
    """SIGINT and SIGTERM handled by a :class:`_StopRequest` within the block."""
    stop = _StopRequest()
    previous = {sig: signal.signal(sig, stop.handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _record_video(job: TrainingJob) -> Path:
    """Record one greedy episode to ``eval.mp4`` and log it."""
    cfg = job.cfg
    video_env = CooperativeCarryEnv(num_envs=1, seed=cfg.seed + 7, **cfg.carry_kwargs())
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        video = record_rollout(video_env, job.run_dir / "eval.mp4", job.alg.greedy_policy)
    video_env.close()
    job.logger.log_video(video, step=job.counters["frames"])
    return video


def _summary(
    job: TrainingJob, ckpt: dict | None, last_eval: dict | None, video, interrupted: bool
) -> dict:
    cfg, best, run_dir = job.cfg, job.best, job.run_dir
    return {
        "run_dir": str(run_dir),
        "checkpoint": str(job.checkpoint_path),
        "episodes": job.counters["episodes"],
        "frames": job.counters["frames"],
        "updates": job.counters["updates"],
        "collector_restarts": job.batches.restarts,
        "episodes_dropped": sum(job.dropped),  # in flight on a lost collector, never logged
        "final_success": last_eval["success_ratio"] if last_eval else None,  # None: not evaluated
        "best_success": best["success_ratio"] if best else None,
        "best_episode": best["episode"] if best else None,
        "best_checkpoint": str(run_dir / BEST_NAME) if best else None,
        "interrupted": interrupted,
        "init_from": None if ckpt else cfg.init_from,  # whose network weights this run started from
        "video": str(video) if video else None,
        "wall_clock_s": job.wall_clock(),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,  # Linux: KiB
    }
