"""The situation map on a Dask cluster started as a cluster runs: ``dask scheduler`` and ``dask worker`` as their own
processes, from another working directory, with only the installed packages importable (the repository root stands
for site-packages: never ``examples/``). A broken cluster must stop the run with an error within a stated time.
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "situations.py"
pytestmark = pytest.mark.slow


def _env(pythonpath: str | None) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(MPLBACKEND="Agg", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    if pythonpath is not None:
        env["PYTHONPATH"] = pythonpath
    return env


def _dask(*args: str, cwd: Path, pythonpath: str | None) -> subprocess.Popen:
    exe = Path(sys.executable).with_name("dask")
    command = [str(exe), *args] if exe.exists() else [sys.executable, "-m", "distributed.cli.dask_" + args[0],
                                                       *args[1:]]
    return subprocess.Popen(command, cwd=cwd, env=_env(pythonpath), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)


def _stop(*procs: subprocess.Popen) -> None:
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGTERM)
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _address(scheduler_file: Path, timeout: float = 60.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if scheduler_file.exists():
            try:
                return json.loads(scheduler_file.read_text())["address"]
            except (ValueError, KeyError):
                pass
        time.sleep(0.2)
    raise AssertionError("the scheduler did not start")


def _wait_for_workers(address: str, n: int, timeout: float = 90.0) -> None:
    from distributed import Client

    with Client(address, timeout=30) as client:
        client.wait_for_workers(n, timeout=timeout)


#: the ``sitecustomize`` of a process on a machine without the project: its packages cannot be imported, whether or
#: not they are installed in this environment (CI installs them; a developer may not)
_ABSENT = """import sys


class _Absent:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("gmrgp", "control", "robots"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, _Absent())
"""


def _without_the_project(folder: Path) -> str:
    """A PYTHONPATH entry whose process cannot import the project's packages."""
    folder.mkdir(exist_ok=True)
    (folder / "sitecustomize.py").write_text(_ABSENT)
    return str(folder)


def _cluster(tmp: Path, scheduler_path: str | None, worker_path: str | None, n_workers: int = 1):
    """A scheduler and ``n_workers`` workers (0: none) in ``tmp``; returns (address, processes)."""
    sched_file = tmp / "scheduler.json"
    procs = [_dask("scheduler", "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file), cwd=tmp,
                   pythonpath=scheduler_path)]
    try:
        address = _address(sched_file)
        if n_workers:
            procs.append(_dask("worker", "--scheduler-file", str(sched_file), "--nworkers", str(n_workers),
                               "--nthreads", "1", "--no-dashboard", cwd=tmp, pythonpath=worker_path))
            _wait_for_workers(address, n_workers)
    except BaseException:
        _stop(*procs)
        raise
    return address, procs


def _situations(*args: str, cwd: Path, timeout: float = 600) -> tuple[subprocess.CompletedProcess, float]:
    start = time.monotonic()
    r = subprocess.run([sys.executable, str(SCRIPT), *args], cwd=cwd, env=_env(str(ROOT)), capture_output=True,
                       text=True, timeout=timeout)
    return r, time.monotonic() - start


def _numbers(path: Path) -> list[dict]:
    """The cells without the times measured by the workers (the only numbers that may differ between runs)."""
    cells = json.loads(path.read_text())["cells"]
    for c in cells:
        for s in c["seeds"]:
            s.pop("wall_s"), s.pop("cpu_s")
    return cells


def test_the_map_runs_on_a_separately_started_cluster_with_the_same_numbers(tmp_path):
    """Scheduler and worker see only the packages: the tasks reference nothing else, and the JSON equals joblib's."""
    ref, run_dir, cluster_dir = tmp_path / "loky", tmp_path / "run", tmp_path / "cluster"
    run_dir.mkdir(), cluster_dir.mkdir()
    r, _ = _situations("--out", str(ref), "--quick", "--seeds", "1", "--no-figures", "--no-progress", cwd=run_dir)
    assert r.returncode == 0, r.stderr
    address, procs = _cluster(cluster_dir, str(ROOT), str(ROOT), n_workers=2)
    try:
        r, seconds = _situations("--out", str(tmp_path / "dask"), "--quick", "--seeds", "1", "--no-figures",
                                 "--no-progress", "--backend", "dask", "--scheduler", address, cwd=run_dir)
    finally:
        _stop(*procs)
    assert r.returncode == 0, r.stderr
    got = json.loads((tmp_path / "dask" / "situations.json").read_text())
    assert got["runs"][-1]["backend"] == "dask" and got["runs"][-1]["seeds_run"] == 5
    assert _numbers(tmp_path / "dask" / "situations.json") == _numbers(ref / "situations.json")
    print(f"situations --quick --seeds 1 on a 2-worker cluster: {seconds:.1f} s")


def test_a_scheduler_address_with_nothing_behind_it_is_an_error_within_the_timeout(tmp_path):
    with socket.socket() as s:  # a free port: nothing listens there
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r, seconds = _situations("--out", str(tmp_path / "out"), "--quick", "--backend", "dask", "--scheduler",
                             f"tcp://127.0.0.1:{port}", "--timeout", "3", cwd=tmp_path, timeout=120)
    assert r.returncode == 2 and "cannot reach" in r.stderr and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()  # argparse's usage, then one line
    assert lines[-1].startswith("situations.py: error: argument --scheduler") and lines[0].startswith("usage:")
    assert sum("error" in line for line in lines) == 1
    assert seconds < 3 + 30  # the timeout plus the interpreter's and the imports' start-up
    print(f"unreachable scheduler, --timeout 3: error after {seconds:.1f} s")


@pytest.mark.parametrize("missing, timeout, message, hint", [
    ("scheduler", 60, "a seed failed on the cluster", "deserializ"),
    ("worker", 10, "no seed finished within 10 s", "installed"),
])
def test_a_cluster_without_the_packages_is_an_error(tmp_path, missing, timeout, message, hint):
    """A scheduler that cannot deserialise the tasks: the run stops with that error at once, well before the timeout.
    A worker that cannot import the packages stops (distributed closes it on the undecodable task): then no seed
    finishes, and the run stops with an error after --timeout seconds."""
    root, nothing = str(ROOT), _without_the_project(tmp_path / "nothing")  # the process without the project
    address, procs = _cluster(tmp_path, *((nothing, root) if missing == "scheduler" else (root, nothing)))
    try:
        r, seconds = _situations("--out", str(tmp_path / "out"), "--quick", "--seeds", "1", "--no-progress",
                                 "--backend", "dask", "--scheduler", address, "--timeout", str(timeout), cwd=tmp_path,
                                 timeout=300)
    finally:
        _stop(*procs)
    assert r.returncode == 1, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(f"situations.py: error: {message}") and hint in last
    assert "Traceback" not in r.stderr
    if missing == "scheduler":
        assert seconds < timeout  # reported as the task fails, before the timeout
    else:
        assert timeout <= seconds < timeout + 40  # the timeout plus the start-up
    print(f"{missing} without the packages, --timeout {timeout}: error after {seconds:.1f} s")


def test_a_cluster_without_workers_is_an_error_after_the_timeout(tmp_path):
    address, procs = _cluster(tmp_path, str(ROOT), None, n_workers=0)
    try:
        r, seconds = _situations("--out", str(tmp_path / "out"), "--quick", "--seeds", "1", "--no-progress",
                                 "--backend", "dask", "--scheduler", address, "--timeout", "5", cwd=tmp_path,
                                 timeout=300)
    finally:
        _stop(*procs)
    assert r.returncode == 1, r.stderr
    assert "no seed finished within 5 s" in r.stderr and "Traceback" not in r.stderr
    assert 5 <= seconds < 5 + 40
    print(f"no worker, --timeout 5: error after {seconds:.1f} s")
