"""``collector=ray collector.ray_address=...``: collectors on a running Ray cluster, learner here.

The cluster is two separate ``ray start --block`` processes (a head with no CPUs, so every
collector actor must land on the worker node, and one worker node), each with this test's own temp
dir and ports; the test stops both by their own process ids (``ray start --block`` stops the
processes it started on SIGTERM). Nothing here calls ``ray.init`` to start a runtime in-process.
Stopping the worker node mid-run leaves the head without CPUs for the collector actors: the run
stops with its checkpoint and one line.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest
import ray

from marl_manip.trainers.checkpoint import load_checkpoint
from marl_manip.trainers.config import load_config
from marl_manip.trainers.fatal import TrainingFailed
from marl_manip.trainers.run_logger import read_csv
from marl_manip.trainers.train import train

RAY = str(Path(sys.executable).with_name("ray"))
REPO = Path(__file__).resolve().parents[2]
WORKER_CPUS = 2
START_TIMEOUT_S = 60  # collector.ray_start_timeout_s of the node-stop run
# (max_restarts + 1) bounded waits for actors, and the run before the stop, fit well inside this.
RUN_TIMEOUT_S = 900
OBJECT_STORE_BYTES = 100 * 1024**2


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ray_start(*args: str, temp_dir: str, log: Path) -> subprocess.Popen:
    ports = [
        f"--node-manager-port={_free_port()}",
        f"--object-manager-port={_free_port()}",
        f"--dashboard-agent-listen-port={_free_port()}",
        f"--dashboard-agent-grpc-port={_free_port()}",
        f"--runtime-env-agent-port={_free_port()}",
        f"--metrics-export-port={_free_port()}",
    ]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    return subprocess.Popen(
        [RAY, "start", "--block", "--node-ip-address=127.0.0.1", f"--temp-dir={temp_dir}"]
        + [*ports, *args],
        env=env,
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        start_new_session=True,  # its own process group: stopped below without touching others
    )


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)  # ray start --block then stops what it started
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)


def _wait_for_nodes(address: str, n: int, procs, logs, timeout: float = 90) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for proc, log in zip(procs, logs, strict=True):
            if proc.poll() is not None:
                pytest.fail(f"ray start exited with {proc.returncode}:\n{log.read_text()[-2000:]}")
        status = subprocess.run(
            [RAY, "status", f"--address={address}"], capture_output=True, text=True
        )
        if status.returncode == 0 and status.stdout.count("node_") >= n:
            return
        time.sleep(1)
    pytest.fail(f"the cluster at {address} did not show {n} nodes within {timeout}s")


@pytest.fixture
def ray_cluster_nodes(tmp_path):
    """A head (0 CPUs) and one worker node (2 CPUs), as separate processes; yields the address and
    the worker node's ``ray start --block`` process."""
    assert not ray.is_initialized(), "another test left Ray running"
    temp_dir = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths are long
    port = _free_port()
    address = f"127.0.0.1:{port}"
    logs = [tmp_path / "head.log", tmp_path / "worker.log"]
    store = f"--object-store-memory={OBJECT_STORE_BYTES}"
    procs = []
    try:
        procs.append(
            _ray_start(
                "--head",
                f"--port={port}",
                f"--ray-client-server-port={_free_port()}",
                "--num-cpus=0",
                "--include-dashboard=false",
                store,
                temp_dir=temp_dir,
                log=logs[0],
            )
        )
        _wait_for_nodes(address, 1, procs, logs[:1])
        procs.append(
            _ray_start(
                f"--address={address}",
                f"--num-cpus={WORKER_CPUS}",
                store,
                temp_dir=temp_dir,
                log=logs[1],
            )
        )
        _wait_for_nodes(address, 2, procs, logs)
        yield address, procs[1]
    finally:
        for proc in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                _stop(proc)
        shutil.rmtree(temp_dir, ignore_errors=True)


@pytest.fixture
def ray_cluster(ray_cluster_nodes):
    """The address of a running head (0 CPUs) + worker node (2 CPUs) cluster."""
    return ray_cluster_nodes[0]


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_training_runs_its_collectors_on_an_existing_ray_cluster(ray_cluster, tiny_overrides):
    cfg = load_config(
        tiny_overrides(
            "collector=ray",
            f"collector.ray_address={ray_cluster}",
            "collector.num_workers=2",
            "collector.ray_num_cpus=1",
            "episodes=8",
        )
    )
    summary = train(cfg)
    assert not ray.is_initialized(), "the driver should leave the cluster after training"
    assert summary["episodes"] >= cfg.episodes and summary["updates"] > 0
    # The cluster outlives the run; a second driver reads from its GCS where the actors ran.
    ray.init(address=ray_cluster, log_to_driver=False)
    try:
        actors = list(ray._private.state.actors().values())  # GCS table; no dashboard needed
        nodes = {n["NodeID"]: n for n in ray.nodes() if n["Alive"]}
    finally:
        ray.shutdown()
    assert len(nodes) == 2, f"both nodes should still be alive: {nodes}"
    collectors = [a for a in actors if "Collector" in a["ActorClassName"]]
    assert len(collectors) == cfg.collector.num_workers, [a["ActorClassName"] for a in actors]
    hosts = {nodes[a["Address"]["NodeID"]]["Resources"].get("CPU", 0) for a in collectors}
    assert hosts == {WORKER_CPUS}, f"collector actors should run on the worker node: {hosts}"


def test_ray_settings_reach_ray_init_and_each_collector_actor():
    cfg = load_config(
        [
            "collector=ray",
            "collector.ray_address=auto",
            "collector.num_workers=8",
            "collector.ray_num_cpus=0.5",
            "collector.ray_num_gpus=0.25",
            "collector.ray_start_timeout_s=20",
        ]
    )
    assert cfg.collector.ray_kwargs() == {
        "ray_init_kwargs": {"address": "auto", "log_to_driver": False},
        "ray_remote_config": {"num_cpus": 0.5, "num_gpus": 0.25},
        "ray_start_timeout_s": 20.0,
    }
    local = load_config(["collector=ray"]).collector.ray_kwargs()
    assert local["ray_init_kwargs"] is None, "no address: make_collector starts its local Ray"


@pytest.mark.parametrize(
    "override, needle",
    [
        ("collector.ray_num_cpus=-1", "collector.ray_num_cpus"),
        ("collector.ray_num_gpus=nan", "collector.ray_num_gpus"),
        ("collector.ray_address=' '", "collector.ray_address"),
        ("collector.ray_start_timeout_s=0", "collector.ray_start_timeout_s"),
    ],
)
def test_bad_ray_settings_fail_naming_the_key(override, needle):
    with pytest.raises(ValueError, match=needle):
        load_config(["collector=ray", override])


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_a_stopped_worker_node_stops_the_run_cleanly_with_a_checkpoint(
    ray_cluster_nodes, tiny_overrides
):
    """The worker node (all the cluster's CPUs) is stopped mid-run, with its collector actors: the
    head has no CPUs for their replacements, which stay pending, so the run cannot go on. It stops
    within ``collector.ray_start_timeout_s`` per restart, with its checkpoint and one line (the
    replacements were refused, or, placed on the node while it drained and lost with it, used up
    ``collector.max_restarts``); a run that hangs instead is stopped by SIGTERM and fails."""
    address, worker_node = ray_cluster_nodes
    cfg = load_config(
        tiny_overrides(
            "collector=ray",
            f"collector.ray_address={address}",
            "collector.num_workers=2",
            "collector.ray_num_cpus=1",
            f"collector.ray_start_timeout_s={START_TIMEOUT_S}",
            "episodes=100000",
            "checkpoint_every_episodes=100000",
        )
    )
    log = Path(cfg.run_dir) / "episodes.csv"

    def stop_the_worker_node() -> None:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not (log.is_file() and len(read_csv(log)) >= 8):
            time.sleep(0.1)
        _stop(worker_node)

    stopper = threading.Thread(target=stop_the_worker_node, daemon=True)
    stopper.start()
    # The run's own clean stop, should it wait past every restart's bound: the test then fails.
    hang = threading.Timer(RUN_TIMEOUT_S, os.kill, (os.getpid(), signal.SIGTERM))
    hang.start()
    try:
        with pytest.raises(TrainingFailed) as stopped:
            train(cfg)
    finally:
        hang.cancel()
    stopper.join(timeout=60)
    message = str(stopped.value)
    assert "\n" not in message and message.endswith(
        f"checkpoint saved at {cfg.run_dir}/checkpoint.pt; resume with resume=true"
    ), message
    assert "Ray collector actor" in message, message
    assert (
        "no replacement could be built: RayActorStartError:" in message
        or f"collector.max_restarts={cfg.collector.max_restarts} allows no more" in message
    ), message
    assert not ray.is_initialized(), "the driver should leave the cluster when it stops"
    state = load_checkpoint(stopped.value.checkpoint)
    assert state["counters"]["episodes"] == len(read_csv(log)) >= 8, (
        "a checkpoint of the last batch"
    )
