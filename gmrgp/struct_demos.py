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

import numpy as np

from .data import DemoFileError, Demonstrations

__all__ = ["read_struct_demos", "POSE_NAMES"]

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
