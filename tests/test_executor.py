"""`sparsepose experiment --executor`: local, local:N and a real Dask cluster write the same results.json.

The cluster is real: a ``dask scheduler`` and two ``dask worker`` processes (one thread each, no
nanny, so a SIGKILL really loses the worker) on 127.0.0.1. Results are compared byte for byte as
JSON after dropping ``driver.RUN_KEYS`` (timing and the command line). Ctrl-C is a SIGINT to the
command's process group, as a terminal sends it, while the run is under way.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from sparsepose.cli import main
from sparsepose.core import dataset
from sparsepose.trainer.data import synth
from sparsepose.trainer.evaluate.executors.base import Done
from sparsepose.trainer.evaluate.executors.registry import make
from sparsepose.trainer.evaluate.executors.serial import SerialExecutor
from sparsepose.trainer.evaluate.experiments.driver import RUN_KEYS

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

distributed = pytest.importorskip("distributed")

#: A small noise experiment: 1 fold x 2 learners (2 models) x 4 test conditions + 1 baseline = 11 tasks.
EXPERIMENT = [
    "experiment",
    "noise",
    "--quick",
    "--quiet",
    "--max-folds",
    "1",
    "--epochs",
    "12",
    "--max-train-frames",
    "800",
]
TASKS = 11
#: The workers import this module (the flaky tasks below) from the tests folder.
ENV = {
    **os.environ,
    "OMP_NUM_THREADS": "1",
    "SPARSEPOSE_TORCH_THREADS": "1",
    "PYTHONPATH": os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]),
}


@pytest.fixture(scope="module")
def data_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ds = synth.generate(subjects=3, minutes=1.0, rate=24.0, seed=5)
    return dataset.save(ds, tmp_path_factory.mktemp("data") / "synth.spd")


def _run(data_file: Path, out: Path, executor: str) -> dict:
    assert main([*EXPERIMENT, "--data", str(data_file), "--out", str(out), "--executor", executor]) == 0
    results = json.loads((out / "results.json").read_text())
    timing = results["timing"]
    assert timing["executor"] == executor and timing["tasks"] == TASKS
    assert 0 < timing["task_seconds"] and 0 < timing["busy"] <= 1  # measured inside the tasks, on their hosts
    assert 1 <= timing["worker_processes"] <= max(2, timing["workers"])  # 2 with a worker killed and one rerun
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []  # the model hand-off folder is gone
    return results


def _result_bytes(results: dict) -> str:
    return json.dumps({k: v for k, v in results.items() if k not in RUN_KEYS}, indent=2)


@pytest.fixture(scope="module")
def sequential(data_file: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    results = _run(data_file, tmp_path_factory.mktemp("seq") / "o", "local")
    assert results["models"] == {"trained": 2, "loaded_from_cache": 0}
    return results


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, list[subprocess.Popen]]]:
    """``dask scheduler`` + 2 ``dask worker --nthreads 1 --no-nanny`` on 127.0.0.1: (address, workers)."""
    port = _free_port()
    address = f"127.0.0.1:{port}"
    log = tmp_path_factory.mktemp("dask")
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [subprocess.Popen([*dask, "--host", "127.0.0.1", "--port", str(port), "--dashboard-address", ":0"],
                              env=ENV, stdout=subprocess.DEVNULL, stderr=open(log / "scheduler.log", "w"))]  # fmt: skip
    workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", f"tcp://{address}",
                                 "--nthreads", "1", "--no-nanny", "--host", "127.0.0.1", "--dashboard-address", ":0",
                                 "--memory-limit", "0", "--name", f"w{i}"],
                                env=ENV, stdout=subprocess.DEVNULL, stderr=open(log / f"worker{i}.log", "w"))
               for i in range(2)]  # fmt: skip
    try:
        with distributed.Client(f"tcp://{address}", timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        yield address, workers
    finally:
        for p in [*workers, *procs]:
            p.terminate()
        for p in [*workers, *procs]:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def test_local_processes_write_the_same_results(data_file: Path, sequential: dict, tmp_path: Path) -> None:
    results = _run(data_file, tmp_path / "o", "local:2")
    assert results["timing"]["workers"] == 2
    assert _result_bytes(results) == _result_bytes(sequential)


def test_dask_cluster_writes_the_same_results(cluster: tuple[str, list], data_file: Path, sequential: dict,
                                              tmp_path: Path) -> None:  # fmt: skip
    results = _run(data_file, tmp_path / "o", f"dask://{cluster[0]}")
    assert _result_bytes(results) == _result_bytes(sequential)


def _flaky(marker: str) -> str:
    """Fails the first time (on whichever worker), then succeeds: a retry ran it."""
    if not os.path.exists(marker):
        Path(marker).write_text("tried")
        raise RuntimeError("first try fails")
    return "second try"


def _always_fails() -> None:
    raise ValueError("broken task")


@pytest.mark.parametrize("where", ["local", "dask"])
def test_a_failed_task_is_retried_then_reported(where: str, cluster: tuple[str, list], tmp_path: Path) -> None:
    ex = SerialExecutor() if where == "local" else make(f"dask://{cluster[0]}")
    try:
        ex.submit("flaky", _flaky, str(tmp_path / "marker"))
        ex.submit("broken", _always_fails)
        done: dict[str, Done] = {d.key: d for d in ex.results()}
    finally:
        ex.close()
    assert done["flaky"].result == "second try" and done["flaky"].error is None
    assert isinstance(done["broken"].error, ValueError) and "broken task" in str(done["broken"].error)


@pytest.mark.parametrize(
    "spec,message",
    [
        ("local:0", "--executor local:0: the number of worker processes must be a positive integer"),
        ("local:", "unknown executor; use local, local:N (N worker processes) or dask://HOST:PORT"),
        ("ray://127.0.0.1:10001", "unknown executor; use local, local:N"),
        ("dask://127.0.0.1", "expected dask://HOST:PORT"),
        ("dask://nohost.invalid:1", "cannot reach the Dask scheduler at dask://nohost.invalid:1"),
    ],
)
def test_bad_executor_specs_are_clear_errors(spec: str, message: str, data_file: Path, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    assert main([*EXPERIMENT, "--data", str(data_file), "--out", str(tmp_path / "o"), "--executor", spec]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


#: The same experiment on 3 folds (33 tasks, 6 models): still running when its first model is stored.
LONGER = [*EXPERIMENT[: EXPERIMENT.index("--max-folds") + 1], "3", *EXPERIMENT[EXPERIMENT.index("--max-folds") + 2 :]]
OLD = {"results.json": '{"old": true}\n', "report.md": "# an earlier run\n"}


def _process_group(pgid: int) -> list[int]:
    """The processes (pid) in process group ``pgid`` (from /proc/PID/stat: the field after state, ppid)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rpartition(")")[2].split()
        except OSError:
            continue  # exited meanwhile
        if int(fields[2]) == pgid:
            found.append(int(stat.parent.name))
    return found


def _interrupt(
    data_file: Path, out: Path, executor: str, sig: int = signal.SIGINT, group: bool = True
) -> tuple[subprocess.CompletedProcess, float, int]:
    """Start the command in its own session over an earlier run's files and, once the first model is
    in the hand-off folder, send ``sig`` to its process group (Ctrl-C: what a terminal does) or to the
    command alone: (result, seconds to exit, process group)."""
    out.mkdir()
    for name, text in OLD.items():
        (out / name).write_text(text)
    err = out.parent / "stderr.txt"
    cmd = [sys.executable, "-m", "sparsepose.cli", *LONGER, "--data", str(data_file), "--out", str(out), "--force",
           "--executor", executor]  # fmt: skip
    with open(err, "w") as f:
        proc = subprocess.Popen(cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=f, start_new_session=True)
        deadline = time.monotonic() + 240
        while proc.poll() is None and not list(out.glob(".models-*/*.spz")) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, f"the run ended before it was interrupted: {err.read_text()}"
        (os.killpg if group else os.kill)(proc.pid, sig)
        t0 = time.monotonic()
        try:
            rc = proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            raise
    return subprocess.CompletedProcess(cmd, rc, "", err.read_text()), time.monotonic() - t0, proc.pid


def _assert_interrupted_cleanly(res: subprocess.CompletedProcess, seconds: float, out: Path, executor: str) -> None:
    assert res.returncode == 130, res.stderr
    assert seconds < 20, f"took {seconds:.1f} s to exit after Ctrl-C"
    assert f"interrupted: the unfinished tasks on --executor {executor} were cancelled" in res.stderr
    assert res.stderr.rstrip().endswith("interrupted") and "Traceback" not in res.stderr, res.stderr
    assert {p.name: p.read_text() for p in out.iterdir()} == OLD  # untouched; no hand-off folder left


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process groups from /proc")
def test_ctrl_c_stops_local_processes_and_leaves_no_worker(data_file: Path, tmp_path: Path) -> None:
    res, seconds, group = _interrupt(data_file, tmp_path / "o", "local:2")
    _assert_interrupted_cleanly(res, seconds, tmp_path / "o", "local:2")
    assert _wait_gone(group) == []  # no worker, fork server or resource tracker left


def _wait_gone(group: int, seconds: float = 15) -> list[int]:
    """Wait until no process of ``group`` is left (the fork server and resource tracker exit once the
    command and the workers are gone): what is still there after ``seconds``."""
    deadline = time.monotonic() + seconds
    while _process_group(group) and time.monotonic() < deadline:
        time.sleep(0.1)
    return _process_group(group)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process groups from /proc")
def test_local_workers_exit_when_the_command_is_killed(data_file: Path, tmp_path: Path) -> None:
    """SIGKILL of the command alone (no chance to cancel anything): its workers notice and exit."""
    res, _, group = _interrupt(data_file, tmp_path / "o", "local:2", signal.SIGKILL, group=False)
    assert res.returncode == -signal.SIGKILL
    assert _wait_gone(group) == []
    assert {p.name: p.read_text() for p in (tmp_path / "o").iterdir() if p.is_file()} == OLD


def test_ctrl_c_cancels_the_clusters_tasks(cluster: tuple[str, list], data_file: Path, tmp_path: Path) -> None:
    """After Ctrl-C the scheduler holds no task of the run, and its workers none once a running task ends."""
    address = cluster[0]
    res, seconds, _ = _interrupt(data_file, tmp_path / "o", f"dask://{address}")
    _assert_interrupted_cleanly(res, seconds, tmp_path / "o", f"dask://{address}")
    ours = ("train ", "test ")
    with distributed.Client(f"tcp://{address}", timeout="30s") as c:
        on_scheduler = c.run_on_scheduler(lambda dask_scheduler: [str(k) for k in dask_scheduler.tasks])
        assert [k for k in on_scheduler if k.startswith(ours)] == []
        deadline, left = time.monotonic() + 60, ["?"]
        while left and time.monotonic() < deadline:
            on_workers = c.run(lambda dask_worker: [str(k) for k in dask_worker.state.tasks])
            left = [k for keys in on_workers.values() for k in keys if k.startswith(ours)]
            time.sleep(0.2)
        assert left == []
        assert c.submit(sum, [1, 2], pure=False).result(30) == 3  # the cluster still works


def test_a_worker_killed_mid_run_is_survived(cluster: tuple[str, list], data_file: Path, sequential: dict,
                                             tmp_path: Path) -> None:  # fmt: skip
    """SIGKILL the worker that is running a task: the scheduler reruns it on the other, results unchanged."""
    address, workers = cluster
    killed: list[int] = []

    def kill_a_busy_worker() -> None:
        with distributed.Client(f"tcp://{address}", timeout="30s") as c:
            pids = c.run(os.getpid)  # worker address -> pid
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                busy = [w for w, tasks in c.processing().items() if any(str(t).startswith("train") for t in tasks)]
                if busy:
                    pid = pids[busy[0]]
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
                time.sleep(0.05)

    watcher = threading.Thread(target=kill_a_busy_worker, daemon=True)
    watcher.start()
    results = _run(data_file, tmp_path / "o", f"dask://{address}")
    watcher.join(5)
    assert len(killed) == 1 and killed[0] in [w.pid for w in workers]
    assert sum(w.poll() is not None for w in workers) == 1  # one worker really died
    assert _result_bytes(results) == _result_bytes(sequential)
