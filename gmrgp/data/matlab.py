"""Demonstrations stored as a MATLAB struct array with one (n_rows, n_points) matrix per demonstration.

The pbdlib / Idiap recordings (e.g. the Baxter valve demonstrations of Tanwani & Calinon, RA-L 2016) store a
(1, M) struct array ``s`` whose field ``Data0`` is, for every demonstration, an 8 × n_points matrix: row 0 the
time, rows 1-3 the position, rows 4-7 a unit quaternion (w, x, y, z). :func:`read_struct_demos` converts such a
file into the :class:`gmrgp.Demonstrations` that :func:`gmrgp.read_demos` returns for the other layouts (kept a
function of its own: the cell-array layout of :func:`gmrgp.read_demos` is a different MATLAB type).
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..frames.tp import TaskFrames
from .readers import DemoFileError, Demonstrations

__all__ = ["read_struct_demos", "read_task_demos", "TaskDemonstrations", "POSE_NAMES"]

#: output names of a pose row: position, then the quaternion (w, x, y, z) (gmrgp.manifolds.CONVENTION)
POSE_NAMES = ("x", "y", "z", "qw", "qx", "qy", "qz")


def _load_mat(path, what: str = "path") -> tuple[str, dict]:
    """``(path, variables)`` of a MATLAB file, or TypeError for a path that is not one, DemoFileError (naming the
    file) for a missing, empty, truncated or non-MAT file: scipy's own exceptions never reach the caller."""
    from scipy.io import loadmat

    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"{what} must be a str or os.PathLike (a .mat file), got {type(path).__name__} {path!r}")
    path = os.fspath(path)
    if isinstance(path, bytes):
        path = os.fsdecode(path)
    if not os.path.exists(path):
        raise DemoFileError(f"{path}: no such file")
    if os.path.isdir(path):
        raise DemoFileError(f"{path}: is a directory, not a .mat file")
    try:
        mat = loadmat(path)
    except Exception as exc:  # scipy raises several kinds (ValueError, TypeError, OSError, zlib) for a bad file
        raise DemoFileError(f"{path}: not a readable .mat file (truncated, or not MATLAB v5-v7.2: "
                            f"{type(exc).__name__}: {exc})") from exc
    return path, mat


def _name(value, what: str) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{what} must be a str, got {type(value).__name__} {value!r}")
    return value


def _numeric_matrix(value, src: str) -> np.ndarray:
    """A MATLAB entry as a finite 2-D float matrix, or DemoFileError naming the element ``src``."""
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf" or arr.ndim != 2:
        kind = "text" if arr.dtype.kind in "US" else f"a {arr.dtype} array"
        raise DemoFileError(f"{src}: expected a numeric matrix, got {kind} of shape {arr.shape}")
    arr = arr.astype(float)
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = (int(k) for k in np.argwhere(bad)[0])
        raise DemoFileError(f"{src}: non-finite value (NaN or inf) at row {r + 1}, column {c + 1} (1-based; "
                            f"{int(bad.sum())} such value(s) in all)")
    return arr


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
        The row holding the time (default 0; negative counts from the last row, as in Python); None: no time row.
    output_names : sequence of str
        Names of the other rows, in order (default the pose's: x, y, z, qw, qx, qy, qz).

    Returns
    -------
    Demonstrations
        ``demos[i]`` (n_points, n_outputs), ``times[i]`` (n_points,) when ``time_row`` is given; the sources name
        ``file[variable(i).field]`` (1-based, as MATLAB).

    Raises
    ------
    TypeError
        An argument of the wrong type (``variable`` or ``field`` not a str, ``time_row`` not an int or None,
        ``output_names`` a single string or holding non-strings).
    DemoFileError
        The file is missing, truncated or not a .mat file, the variable or field is absent, a demonstration is not a
        numeric matrix (e.g. text), holds a NaN or inf (its row and column are named), has another number of rows
        than ``output_names`` (plus the time row), or its time does not increase; ``time_row`` lies outside the
        rows.
    """
    variable, field = _name(variable, "variable"), _name(field, "field")
    if isinstance(output_names, str) or not isinstance(output_names, Sequence):
        raise TypeError(f"output_names must be a sequence of str (one per output row), got "
                        f"{type(output_names).__name__} {output_names!r}")
    names = tuple(output_names)
    if not names or not all(isinstance(n, str) for n in names):
        raise TypeError(f"output_names must be a non-empty sequence of str, got {list(names)!r}")
    if len(set(names)) != len(names):
        raise ValueError(f"output_names has repeated names: {list(names)}")
    if time_row is not None and (isinstance(time_row, (bool, np.bool_)) or not isinstance(time_row, numbers.Integral)):
        raise TypeError(f"time_row must be an int or None, got {type(time_row).__name__} {time_row!r}")
    n_rows = len(names) + (time_row is not None)
    if time_row is not None and not -n_rows <= time_row < n_rows:
        raise ValueError(f"time_row={time_row} is outside the {n_rows} rows (time and {', '.join(names)}): it must "
                         f"lie in [{-n_rows}, {n_rows - 1}]")
    row = None if time_row is None else int(time_row) % n_rows  # negative: from the last row, as in Python
    path, mat = _load_mat(path)
    if variable not in mat:
        raise DemoFileError(f"{path}: no variable {variable!r}; the variables are "
                            f"{sorted(k for k in mat if not k.startswith('__'))}")
    arr = mat[variable]
    if arr.dtype.names is None or field not in arr.dtype.names:
        have = [] if arr.dtype.names is None else list(arr.dtype.names)
        raise DemoFileError(f"{path}: {variable!r} is not a struct array with the field {field!r} (fields {have})")
    demos, times, sources = [], [], []
    keep = [r for r in range(n_rows) if r != row]
    for i, cell in enumerate(arr.ravel(order="F")):  # MATLAB's linear order
        src = f"{path}[{variable}({i + 1}).{field}]"
        data = _numeric_matrix(cell[field], src)
        if data.shape[0] != n_rows:
            raise DemoFileError(f"{src}: expected a matrix of {n_rows} rows ({'time, ' if row is not None else ''}"
                                f"{', '.join(names)}), got shape {data.shape}")
        if data.shape[1] < 2:
            raise DemoFileError(f"{src}: a demonstration needs at least 2 samples, found {data.shape[1]}")
        if row is not None and not (np.diff(data[row]) > 0).all():
            k = int(np.flatnonzero(np.diff(data[row]) <= 0)[0]) + 1
            raise DemoFileError(f"{src}: the time (row {row + 1}, 1-based) does not increase at sample {k + 1} "
                                f"({data[row, k - 1]:g} then {data[row, k]:g}); is time_row={time_row} the time?")
        demos.append(np.ascontiguousarray(data[keep].T))
        if row is not None:
            times.append(data[row].copy())
        sources.append(src)
    if not demos:
        raise DemoFileError(f"{path}: {variable!r} holds no demonstration")
    return Demonstrations(demos, times if row is not None else None, None, names, (),
                          "t" if row is not None else None, tuple(sources))


# ------------------------------------------------------------------------- task-parameterized (pbdlib layout)
@dataclass(frozen=True, eq=False)
class TaskDemonstrations:
    """Demonstrations with their task frames: ``x[m]`` (T_m, n_inputs), ``y[m]`` (T_m, n_outputs), ``frames[m]``."""

    x: list[np.ndarray]
    y: list[np.ndarray]
    frames: list[TaskFrames]

    def __len__(self) -> int:
        return len(self.frames)


def _rows(value, what: str) -> list[int]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence | np.ndarray):
        raise TypeError(f"{what} must be a sequence of int (rows of the data), got {type(value).__name__} {value!r}")
    rows = list(value)
    if not rows:
        raise ValueError(f"{what} is empty: give at least one row")
    for r in rows:
        if isinstance(r, (bool, np.bool_)) or not isinstance(r, numbers.Integral):
            raise TypeError(f"{what} must hold ints (rows of the data), got {type(r).__name__} {r!r}")
        if r < 0:
            raise ValueError(f"{what} must hold non-negative rows, got {r}")
    if len(set(rows)) != len(rows):
        raise ValueError(f"{what} repeats a row: {rows}")
    return [int(r) for r in rows]


def _field(rec, name: str, src: str, fields) -> np.ndarray:
    if fields is None or name not in fields:
        raise DemoFileError(f"{src}: no field {name!r}; the fields are {[] if fields is None else list(fields)}")
    return rec[name]


def _output_block(frame, fsrc: str, i: list[int], o: list[int], need: int) -> tuple[np.ndarray, np.ndarray]:
    """The outputs' block (A_oo, b_o) of one pbdlib frame ``fsrc`` (``file[s(m).p(j)``), checked: A square with at
    least ``need`` rows, b of its size, the outputs not mixed with other rows, the inputs passed unchanged."""
    a = _numeric_matrix(frame["A"], f"{fsrc}.A]")
    b = _numeric_matrix(np.atleast_2d(frame["b"]), f"{fsrc}.b]").ravel()
    if a.shape[0] != a.shape[1] or a.shape[0] < need:
        raise DemoFileError(f"{fsrc}.A]: expected a square matrix of at least {need} rows (the rows "
                            f"{sorted(i + o)} it acts on), got shape {a.shape}")
    if b.size != a.shape[0]:
        raise DemoFileError(f"{fsrc}.b]: expected {a.shape[0]} values (one per row of A), got {b.size}")
    rest = np.setdiff1d(np.arange(a.shape[0]), o)
    scale = max(1.0, float(np.abs(a).max()))
    if rest.size and (np.abs(a[np.ix_(o, rest)]).max() > 1e-12 * scale
                      or np.abs(a[np.ix_(rest, o)]).max() > 1e-12 * scale):
        raise DemoFileError(f"{fsrc}.A]: mixes the output rows {o} with others")
    if not (np.allclose(a[np.ix_(i, i)], np.eye(len(i)), rtol=0, atol=1e-12)
            and np.allclose(b[i], 0.0, rtol=0, atol=1e-12)):
        raise DemoFileError(f"{fsrc}]: transforms the input rows {i} (A must be the identity and b zero on them)")
    return a[np.ix_(o, o)], b[o]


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
        Rows of ``data`` (and of each frame) that are the inputs (time) and the outputs (e.g. the position); 0-based,
        disjoint.
    struct, data : str
        Names of the struct array and of its data field.

    Raises
    ------
    TypeError
        ``path`` is not a path, ``struct`` / ``data`` not a str, the rows not sequences of int.
    ValueError
        The rows are empty, negative, repeated, or shared by the inputs and the outputs.
    DemoFileError
        (a ValueError) The file is missing, truncated or not a .mat file; it lacks the struct array or a field; an
        entry is not a finite numeric matrix (e.g. text, NaN; its row and column are named); a row lies outside the
        data; a frame's A or b has the wrong size, is singular on the outputs, mixes the outputs with other rows or
        transforms the inputs; a demonstration has no frame, or another number of frames than the first. Every
        message names the file and the element, as ``file[s(m).p(j).A]`` (1-based, as MATLAB).
    """
    struct, data = _name(struct, "struct"), _name(data, "data")
    i, o = _rows(input_rows, "input_rows"), _rows(output_rows, "output_rows")
    if set(i) & set(o):
        raise ValueError(f"input_rows {i} and output_rows {o} share row(s) {sorted(set(i) & set(o))}")
    path, mat = _load_mat(path)
    if struct not in mat:
        raise DemoFileError(f"{path}: no struct array {struct!r}; the variables are "
                            f"{sorted(k for k in mat if not k.startswith('__'))}")
    s = mat[struct]
    if s.dtype.names is None:
        raise DemoFileError(f"{path}: {struct!r} is not a struct array (a {s.dtype} array of shape {s.shape})")
    if s.size == 0:
        raise DemoFileError(f"{path}: {struct!r} holds no demonstration")
    xs, ys, frames = [], [], []
    need = max(i + o) + 1
    for m, rec in enumerate(s.ravel(order="F")):
        src = f"{path}[{struct}({m + 1})]"
        d = _numeric_matrix(_field(rec, data, src, s.dtype.names), f"{src[:-1]}.{data}]")
        if d.shape[0] < need:
            raise DemoFileError(f"{src[:-1]}.{data}]: has {d.shape[0]} rows, but input_rows {i} and output_rows {o} "
                                f"need {need}")
        p = np.asarray(_field(rec, "p", src, s.dtype.names))
        if p.dtype.names is None or not {"A", "b"} <= set(p.dtype.names) or p.size == 0:
            have = [] if p.dtype.names is None else list(p.dtype.names)
            raise DemoFileError(f"{src[:-1]}.p]: expected a non-empty struct array of frames with fields 'A' and 'b' "
                                f"(got fields {have}, {p.size} entries)")
        blocks = [_output_block(frame, f"{src[:-1]}.p({j + 1})", i, o, need)
                  for j, frame in enumerate(p.ravel(order="F"))]
        a_list, b_list = [a for a, _ in blocks], [b for _, b in blocks]
        try:
            fr = TaskFrames(np.array(a_list), np.array(b_list))
        except ValueError as exc:
            raise DemoFileError(f"{src[:-1]}.p]: {exc}") from exc
        if frames and fr.n_frames != frames[0].n_frames:
            raise DemoFileError(f"{src[:-1]}.p]: {fr.n_frames} frames, but {struct}(1) has {frames[0].n_frames}: "
                                "every demonstration needs the same frames")
        xs.append(d[i].T.copy())
        ys.append(d[o].T.copy())
        frames.append(fr)
    return TaskDemonstrations(xs, ys, frames)
