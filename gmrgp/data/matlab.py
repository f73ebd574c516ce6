"""Demonstrations stored as a MATLAB struct array with one (n_rows, n_points) matrix per demonstration.

The pbdlib / Idiap recordings (e.g. the Baxter valve demonstrations of Tanwani & Calinon, RA-L 2016) store a
(1, M) struct array ``s`` whose field ``Data0`` is, for every demonstration, an 8 × n_points matrix: row 0 the
time, rows 1-3 the position, rows 4-7 a unit quaternion (w, x, y, z). :func:`read_struct_demos` converts such a
file into the :class:`gmrgp.Demonstrations` that :func:`gmrgp.read_demos` returns for the other layouts (kept a
function of its own: the cell-array layout of :func:`gmrgp.read_demos` is a different MATLAB type).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..frames.tp import TaskFrames
from .readers import DemoFileError, Demonstrations

__all__ = ["read_struct_demos", "read_task_demos", "TaskDemonstrations", "POSE_NAMES"]

#: output names of a pose row: position, then the quaternion (w, x, y, z) (gmrgp.manifolds.CONVENTION)
POSE_NAMES = ("x", "y", "z", "qw", "qx", "qy", "qz")


def read_struct_demos(path: str | os.PathLike, variable: str = "s", field: str = "Data0", time_row: int | None = 0,
                      output_names: Sequence[str] = POSE_NAMES) -> Demonstrations:
    """Read the demonstrations of a MATLAB struct array: demonstration i is ``variable[i].field``, rows = channels.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.mat`` file (MATLAB v5-v7.2, read by ``scipy.io.loadmat``).
    variable : str
        The struct array (default ``"s"``).
    field : str
        The field holding each demonstration's (n_rows, n_points) matrix (default ``"Data0"``).
    time_row : int or None
        The row holding the time (default 0); None: no time row.
    output_names : sequence of str
        Names of the other rows, in order (default the pose's: x, y, z, qw, qx, qy, qz).

    Returns
    -------
    Demonstrations
        ``demos[i]`` (n_points, n_outputs), ``times[i]`` (n_points,) when ``time_row`` is given; the sources name
        ``file[variable(i).field]`` (1-based, as MATLAB).

    Raises
    ------
    DemoFileError
        The file is missing or not a .mat file, the variable or field is absent, or a demonstration has another
        number of rows than ``output_names`` (plus the time row).
    """
    from scipy.io import loadmat

    path = os.fspath(path)
    try:
        mat = loadmat(path)
    except FileNotFoundError as exc:
        raise DemoFileError(f"{path}: no such file") from exc
    except Exception as exc:  # scipy raises several kinds for a malformed file
        raise DemoFileError(f"{path}: not a readable .mat file ({exc})") from exc
    if variable not in mat:
        raise DemoFileError(f"{path}: no variable {variable!r}; the variables are "
                            f"{sorted(k for k in mat if not k.startswith('__'))}")
    arr = mat[variable]
    if arr.dtype.names is None or field not in arr.dtype.names:
        have = [] if arr.dtype.names is None else list(arr.dtype.names)
        raise DemoFileError(f"{path}: {variable!r} is not a struct array with the field {field!r} (fields {have})")
    names = tuple(output_names)
    n_rows = len(names) + (time_row is not None)
    demos, times, sources = [], [], []
    for i, cell in enumerate(arr.ravel()):
        src = f"{path}[{variable}({i + 1}).{field}]"
        data = np.asarray(cell[field], dtype=float)
        if data.ndim != 2 or data.shape[0] != n_rows:
            raise DemoFileError(f"{src}: expected a matrix of {n_rows} rows ({'time, ' if time_row is not None else ''}"
                                f"{', '.join(names)}), got shape {data.shape}")
        keep = [r for r in range(n_rows) if r != time_row]
        demos.append(np.ascontiguousarray(data[keep].T))
        if time_row is not None:
            times.append(data[time_row].copy())
        sources.append(src)
    if not demos:
        raise DemoFileError(f"{path}: {variable!r} holds no demonstration")
    return Demonstrations(demos, times if time_row is not None else None, None, names, (),
                          "t" if time_row is not None else None, tuple(sources))


# ------------------------------------------------------------------------- task-parameterized (pbdlib layout)
@dataclass(frozen=True, eq=False)
class TaskDemonstrations:
    """Demonstrations with their task frames: ``x[m]`` (T_m, n_inputs), ``y[m]`` (T_m, n_outputs), ``frames[m]``."""

    x: list[np.ndarray]
    y: list[np.ndarray]
    frames: list[TaskFrames]

    def __len__(self) -> int:
        return len(self.frames)


def read_task_demos(path, *, input_rows: Sequence[int] = (0,), output_rows: Sequence[int] = (1, 2, 3),
                    struct: str = "s", data: str = "Data0") -> TaskDemonstrations:
    """Read task-parameterized demonstrations from a MATLAB file in pbdlib's layout (e.g. the Baxter valve set).

    The file holds a struct array ``struct`` with, for demonstration m, ``data`` (rows: variables, columns: samples)
    and ``p``, a struct array of frames with ``A`` (R, R) and ``b`` (R,) acting on the stacked R-row vector of
    which ``data``'s rows are the first ones. The outputs' block of each frame is kept; it must not mix the outputs
    with other rows, and the inputs must pass unchanged (A = I, b = 0 on them).

    Parameters
    ----------
    path : str or os.PathLike
    input_rows, output_rows : sequence of int
        Rows of ``data`` (and of each frame) that are the inputs (time) and the outputs (e.g. the position).
    struct, data : str
        Names of the struct array and of its data field.

    Raises
    ------
    ValueError
        The file lacks the fields, or a frame mixes the outputs with other rows or transforms the inputs.
    """
    from scipy.io import loadmat

    try:
        s = loadmat(path)[struct]
    except KeyError as exc:
        raise ValueError(f"{path!r} has no struct array {struct!r}") from exc
    i, o = list(input_rows), list(output_rows)
    xs, ys, frames = [], [], []
    for m in range(s.size):
        rec = s.flat[m]
        try:
            d, p = np.asarray(rec[data], float), rec["p"]
        except (KeyError, ValueError) as exc:
            raise ValueError(f"{path!r}: {struct}[{m}] lacks {data!r} or 'p' ({exc})") from exc
        a_list, b_list = [], []
        for j in range(p.size):
            a, b = np.asarray(p.flat[j]["A"], float), np.asarray(p.flat[j]["b"], float).ravel()
            rest = np.setdiff1d(np.arange(a.shape[0]), o)
            scale = max(1.0, float(np.abs(a).max()))
            if np.abs(a[np.ix_(o, rest)]).max() > 1e-12 * scale or np.abs(a[np.ix_(rest, o)]).max() > 1e-12 * scale:
                raise ValueError(f"{path!r}: frame {j} of demonstration {m} mixes the output rows {o} with others")
            if not (np.allclose(a[np.ix_(i, i)], np.eye(len(i)), rtol=0, atol=1e-12)
                    and np.allclose(b[i], 0.0, rtol=0, atol=1e-12)):
                raise ValueError(f"{path!r}: frame {j} of demonstration {m} transforms the input rows {i}")
            a_list.append(a[np.ix_(o, o)])
            b_list.append(b[o])
        xs.append(d[i].T.copy())
        ys.append(d[o].T.copy())
        frames.append(TaskFrames(np.array(a_list), np.array(b_list)))
    return TaskDemonstrations(xs, ys, frames)
