"""Argument types and output helpers shared by the example scripts (imported from the scripts' own folder).

Every type function raises ``argparse.ArgumentTypeError``, which argparse turns into one line naming the argument
and exit status 2; checks that need the whole command line (an output folder that cannot be created, a file that
cannot be written) go through :func:`check_outputs`, which calls ``parser.error`` before any work starts.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import platform
import tempfile
from contextlib import contextmanager
from pathlib import Path

from gmrgp.io import atomic_write


def _integer_at_least(minimum: int, what: str):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    parse.__doc__ = f"An integer >= {minimum}."
    return parse


positive_int = _integer_at_least(1, "a positive integer")
non_negative_int = _integer_at_least(0, "a non-negative integer")


def positive_float(text: str) -> float:
    """A finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not math.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"expected a finite positive number, got {text!r}")
    return value


def _writable_folder(folder: Path) -> str | None:
    """None when ``folder`` exists (or can be created) and accepts a file; else why not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as exc:
        return f"cannot write into {str(folder)!r}: {exc.strerror or exc}"
    return None


def check_outputs(parser: argparse.ArgumentParser, folders: dict[str, Path] | None = None,
                  files: dict[str, Path] | None = None) -> None:
    """``parser.error`` (exit 2, one line) unless every output folder and file can be written, before the work.

    ``folders`` and ``files`` map the option's name (e.g. ``"--out"``) to its path; a file's folder must exist.
    """
    for name, folder in (folders or {}).items():
        why = _writable_folder(Path(folder))
        if why:
            parser.error(f"argument {name}: {why}")
    for name, path in (files or {}).items():
        path = Path(path)
        if path.is_dir():
            parser.error(f"argument {name}: {str(path)!r} is a folder, expected a file name")
        folder = path.parent
        if not folder.is_dir():
            parser.error(f"argument {name}: the folder {str(folder)!r} does not exist")
        why = _writable_folder(folder)  # the file is written atomically: a new file in its folder, then a rename
        if why or (path.exists() and not os.access(path, os.W_OK)):
            parser.error(f"argument {name}: {str(path)!r} cannot be written ({why or 'permission denied'})")


def write_json(path: Path, data: object, indent: int | None = 1) -> Path:
    """Write ``data`` as JSON atomically (``gmrgp.io.atomic_write``: a temporary file, fsync, ``os.replace``)."""
    with atomic_write(path, "w") as f:
        json.dump(data, f, indent=indent)
    return Path(path)


def save_figure(fig, path: Path, **savefig_kwargs) -> Path:
    """``fig.savefig`` atomically, in the format of the path's suffix: a failed write keeps the previous figure."""
    path = Path(path)
    with atomic_write(path) as f:
        fig.savefig(f, format=path.suffix.lstrip(".") or "png", **savefig_kwargs)
    return path


def cpu_flags() -> dict[str, bool]:
    """The CPU's SIMD flags that change numpy's speed (avx2, avx512f), from /proc/cpuinfo (False elsewhere)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    flags: set[str] = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    return {"avx2": "avx2" in flags, "avx512f": "avx512f" in flags}


#: the environment variable that switches gmrgp's compiled state-space filter off ("0"): its blocked numpy filter
FILTER_SWITCH = "GMRGP_NUMBA"


def filter_kind() -> str:
    """Which filter gmrgp's state-space engine runs here: 'compiled' (numba installed, the `fast` extra, and
    ``GMRGP_NUMBA`` not "0") or 'numpy' (the blocked filter)."""
    off = os.environ.get(FILTER_SWITCH, "").strip().lower() in ("0", "false", "no", "off")
    return "numpy" if off or importlib.util.find_spec("numba") is None else "compiled"


@contextmanager
def numpy_filter():
    """The blocked numpy filter of the state-space engine for the duration of a ``with`` block (a benchmark's
    reference in the same run)."""
    saved = os.environ.get(FILTER_SWITCH)
    os.environ[FILTER_SWITCH] = "0"
    try:
        yield
    finally:
        if saved is None:
            os.environ.pop(FILTER_SWITCH, None)
        else:
            os.environ[FILTER_SWITCH] = saved


def machine() -> dict:
    """Python, numpy and processor of the run, with :func:`cpu_flags`, the load average (a shared machine's other
    work slows long timings; ratios measured in the same run are what to compare) and the state-space filter."""
    import numpy as np

    return {"python": platform.python_version(), "numpy": np.__version__, "processor": platform.machine(),
            "cpu_flags": cpu_flags(), "cpus": os.cpu_count(),
            "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
            "statespace_filter": filter_kind()}


def update_bench(path: Path, section: str, rows: list[dict]) -> Path:
    """Write one benchmark's rows into the collected file (``bench.json``) under ``section``, keeping the other
    benchmarks' sections; each row: name, value, reference, ratio, target, met."""
    path = Path(path)
    try:
        data = json.loads(path.read_text()) if path.is_file() else {}
    except (OSError, ValueError):
        data = {}
    data[section] = {"machine": machine(), "rows": rows}
    return write_json(path, data, indent=2)



@contextmanager
def dask_client(parser, backend: str, scheduler: str | None, workers: int, timeout: float):
    """The Dask client of ``--backend dask`` for the ``with`` block (None for another backend), closed after it: a
    local cluster of ``workers`` processes, or the scheduler at ``scheduler`` reached within ``timeout`` s. A missing
    dask or an unreachable scheduler is a bad argument: one line and exit status 2."""
    if backend != "dask":
        yield None
        return
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        parser.error('argument --backend: dask needs dask.distributed (pip install "gmrgp[cluster]")')
    cluster = None
    try:
        if scheduler is None:
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1)
            client = Client(cluster)
        else:
            client = Client(scheduler, timeout=timeout)
    except (OSError, ValueError, TimeoutError) as exc:
        parser.error(f"argument --scheduler: cannot reach {scheduler!r} within {timeout:g} s: {exc}")
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
