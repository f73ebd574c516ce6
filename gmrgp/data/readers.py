"""Reading demonstrations from files: CSV, NPZ and MATLAB ``.mat`` cell arrays (of per-demonstration matrices, or
of structs as in the 2-D handwritten letters).

Every reader returns a :class:`Demonstrations`: a list of (n_points_i, n_outputs) arrays (lengths may differ),
optional per-demonstration times and extra inputs, the column names and where each demonstration came from.
:meth:`Demonstrations.to_xy` turns them into the stacked ``x, y`` that :class:`gmrgp.GaussianMixture` and
:class:`gmrgp.GMRGP` take (resampling unequal lengths first).

Only numpy, scipy (for ``.mat``) and the standard ``csv`` module are used.
"""

from __future__ import annotations

import csv
import glob
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path as _Path
from typing import NamedTuple

import numpy as np

from .._checks import integer, real
from .demos import resample_demos, stack_demos, time_input

__all__ = ["Demonstrations", "DemoFileError", "read_demos"]

_EXTENSIONS = (".csv", ".npz", ".mat")
_TIME_NAMES = ("t", "time")
Column = str | int


class DemoFileError(ValueError):
    """A demonstration file is missing, empty, malformed, or does not hold the columns asked for."""


class DemoSequence(Sequence):
    """A sequence of demonstrations (``self.demos``), the base of :class:`Demonstrations` and
    :class:`~gmrgp.align.Alignment`: ``len``, iteration, ``[k]`` (one array) and ``[a:b]`` or ``[[i, j]]`` (the same
    kind of object with those demonstrations only, made by the subclass's ``_subset(keep)``)."""

    def __len__(self) -> int:
        return len(self.demos)

    def __iter__(self):
        return iter(self.demos)

    def __getitem__(self, index):
        n = len(self.demos)
        if isinstance(index, slice):
            return self._subset(list(range(n)[index]))
        if isinstance(index, Sequence) and not isinstance(index, str):
            return self._subset([range(n)[integer(i, "index", -n)] for i in index])
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise TypeError(f"index must be an int, a slice or a list of ints, got {type(index).__name__}")
        return self.demos[index]

    def _subset(self, keep: list[int]):
        raise NotImplementedError


@dataclass(frozen=True, repr=False, eq=False)
class Demonstrations(DemoSequence):
    """Demonstrations read from files: a sequence of (n_points_i, n_outputs) arrays.

    ``len(demos)``, ``for d in demos`` and ``demos[k]`` give the number of demonstrations, their output arrays and
    one of them; ``demos[a:b]`` (a slice, or a list of indices) is a :class:`Demonstrations` of those only (their
    times, inputs and sources with them).

    Attributes
    ----------
    demos : list of ndarray, each shape (n_points_i, n_outputs)
        The outputs of every demonstration (lengths may differ).
    times : list of ndarray, each shape (n_points_i,), or None
        The time of every sample, when the source has a time column.
    inputs : list of ndarray, each shape (n_points_i, n_extra_inputs), or None
        Extra input columns (besides time), when asked for.
    output_names : tuple of str
        Names of the output columns.
    input_names : tuple of str
        Names of the extra input columns (empty when there are none).
    time_name : str or None
        Name of the time column.
    sources : tuple of str
        Where each demonstration came from (``"file.csv"``, ``"file.csv[id=3]"``, ``"file.npz[arr_0]"``, ...).
    """

    demos: list[np.ndarray]
    times: list[np.ndarray] | None
    inputs: list[np.ndarray] | None
    output_names: tuple[str, ...]
    input_names: tuple[str, ...]
    time_name: str | None
    sources: tuple[str, ...]

    def _subset(self, keep: list[int]) -> Demonstrations:
        def pick(items):
            return None if items is None else [items[i] for i in keep]

        return Demonstrations(pick(self.demos), pick(self.times), pick(self.inputs), self.output_names,
                              self.input_names, self.time_name, tuple(pick(list(self.sources))))

    def __repr__(self) -> str:
        lengths = self.lengths
        n = f"{lengths[0]}" if (lengths == lengths[0]).all() else f"{lengths.min()}..{lengths.max()}"
        parts = [f"{self.n_demos} demonstrations", f"{n} samples", f"outputs {list(self.output_names)}"]
        if self.input_names:
            parts.append(f"inputs {list(self.input_names)}")
        if self.times is not None:
            t0, t1 = min(float(t[0]) for t in self.times), max(float(t[-1]) for t in self.times)
            parts.append(f"time {self.time_name!r} {t0:g}..{t1:g}")
        else:
            parts.append("no time")
        src = self.sources[0] if self.n_demos == 1 else f"{self.sources[0]} … {self.sources[-1]}"
        return f"Demonstrations({', '.join(parts)}; from {src})"

    @property
    def n_demos(self) -> int:
        """Number of demonstrations."""
        return len(self.demos)

    @property
    def n_outputs(self) -> int:
        """Number of output dimensions."""
        return self.demos[0].shape[1]

    @property
    def lengths(self) -> np.ndarray:
        """Number of samples of every demonstration, shape (n_demos,)."""
        return np.array([d.shape[0] for d in self.demos])

    def to_xy(self, n_points: int | None = None, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Stack the demonstrations one after the other as model inputs ``x`` and outputs ``y``.

        Demonstrations of unequal lengths (or when ``n_points`` is given) are first resampled to a common length,
        linearly in normalised time (:func:`gmrgp.resample_demos`); align them by time warping first with
        :func:`gmrgp.align_demos` when their speeds differ.

        The input ``x`` is, in this order: the time (when there is a time column and ``dt`` is None; after
        resampling, the mean over the demonstrations of their resampled times), then the extra input columns. With
        neither a time column nor extra inputs, or when ``dt`` is given, the time is the paper's
        ``dt · (1, ..., n_points)`` (``dt`` defaults to 0.01).

        Parameters
        ----------
        n_points : int, optional
            Common number of samples per demonstration (default: the common length when all are equal, else
            the median length).
        dt : float, optional
            Sampling period of a synthetic time input replacing the time column.

        Returns
        -------
        x : ndarray, shape (n_demos * n_points, n_inputs)
        y : ndarray, shape (n_demos * n_points, n_outputs)
        """
        lengths = self.lengths
        if n_points is None:
            n = int(lengths[0]) if (lengths == lengths[0]).all() else int(np.median(lengths))
        else:
            n = integer(n_points, "n_points", 2)
        if dt is not None:
            dt = real(dt, "dt", low=0.0, low_open=True)

        def common(arrays: list[np.ndarray]) -> list[np.ndarray]:
            if all(a.shape[0] == n for a in arrays):
                return arrays
            return resample_demos(arrays, n)

        y = stack_demos(common(self.demos))[1]
        time_col = None
        if self.times is not None and dt is None:
            time_col = np.mean(common([t[:, None] for t in self.times]), axis=0)
        elif self.inputs is None or dt is not None:
            time_col = time_input(n, 0.01 if dt is None else dt)
        extra = common(self.inputs) if self.inputs is not None else [None] * self.n_demos
        blocks = [np.hstack([c for c in (time_col, e) if c is not None]) for e in extra]
        return np.vstack(blocks), y

    def resampled(self, n_points: int) -> Demonstrations:
        """The same demonstrations resampled to ``n_points`` samples each (linearly in normalised time)."""
        n = integer(n_points, "n_points", 2)
        times = None if self.times is None else [r[:, 0] for r in resample_demos([t[:, None] for t in self.times], n)]
        inputs = None if self.inputs is None else resample_demos(self.inputs, n)
        return Demonstrations(resample_demos(self.demos, n), times, inputs, self.output_names, self.input_names,
                              self.time_name, self.sources)


# ---------------------------------------------------------------------------------------------- file discovery
def _natural_key(text: str) -> list:
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", text)]


def _expand_paths(path) -> list[str]:
    if isinstance(path, (str, os.PathLike)):
        p = os.fspath(path)
        if _is_bag(p):
            return [p]
        if os.path.isdir(p):
            bags = [os.path.join(p, f) for f in os.listdir(p) if _is_bag(os.path.join(p, f))]
            if bags:  # a folder of ROS 2 bags: one source each
                return sorted(bags, key=_natural_key)
            files = [os.path.join(p, f) for f in os.listdir(p) if f.lower().endswith(_EXTENSIONS)]
            if not files:
                raise DemoFileError(f"path {p!r} is a directory without .csv, .npz or .mat files")
        elif any(ch in p for ch in "*?["):
            files = glob.glob(p)
            if not files:
                raise DemoFileError(f"path {p!r} matches no file")
        else:
            if not os.path.isfile(p):
                raise DemoFileError(f"path {p!r} does not exist")
            return [p]
        return sorted(files, key=_natural_key)
    if isinstance(path, Sequence) and not isinstance(path, bytes):
        if len(path) == 0:
            raise ValueError("path is an empty list: give at least one file")
        out = []
        for p in path:
            if not isinstance(p, (str, os.PathLike)):
                raise TypeError(f"path must hold file names, got {type(p).__name__} {p!r}")
            out.extend(_expand_paths(p))
        return out
    raise TypeError(f"path must be a file name, a directory, a glob pattern or a list of file names, got "
                    f"{type(path).__name__}")


# ---------------------------------------------------------------------------------------------- column selection
def _column_index(names: list[str], col: Column, source: str, what: str) -> int:
    if isinstance(col, bool) or not isinstance(col, (str, int, np.integer)):
        raise TypeError(f"{what} must name columns by str or int, got {type(col).__name__} {col!r}")
    if isinstance(col, str):
        if col in names:
            return names.index(col)
        raise DemoFileError(f"{source}: no column {col!r} ({what}); the columns are {names}")
    if not -len(names) <= col < len(names):
        raise DemoFileError(f"{source}: column {col} ({what}) is out of range; there are {len(names)} columns {names}")
    return int(col) % len(names)


def _as_columns(spec, what: str) -> list[Column] | None:
    if spec is None:
        return None
    if isinstance(spec, (str, int, np.integer)) and not isinstance(spec, bool):
        return [spec]
    if isinstance(spec, Sequence):
        return list(spec)
    raise TypeError(f"{what} must be a column name, an index or a list of them, got {type(spec).__name__}")


@dataclass
class _Selection:
    time: Column | None | str
    inputs: list[Column] | None
    outputs: list[Column] | None
    demo_id: Column | None
    dt: float | str | None = None


class _Part(NamedTuple):
    """One demonstration as read: outputs, times, extra inputs, their column names, and its source."""

    y: np.ndarray
    t: np.ndarray | None
    u: np.ndarray | None
    output_names: list[str]
    time_name: str | None
    input_names: list[str]
    source: str


def _split_table(table: np.ndarray, names: list[str], sel: _Selection, source: str, lines: np.ndarray | None,
                 ids: np.ndarray | None = None) -> list[_Part]:
    """Split one table (n_rows, n_cols) into demonstrations. ``lines`` gives the file line of every row (for
    messages); ``ids`` the demo-id column as text."""
    used: set[int] = set()
    id_name = None
    if sel.demo_id is not None:
        used.add(_column_index(names, sel.demo_id, source, "demo_id"))
        id_name = names[_column_index(names, sel.demo_id, source, "demo_id")]
    t_idx = None
    if sel.time == "auto":
        lowered = [n.strip().lower() for n in names]
        t_idx = next((lowered.index(n) for n in _TIME_NAMES if n in lowered), None)
    elif sel.time is not None:
        t_idx = _column_index(names, sel.time, source, "time")
    if t_idx is not None:
        used.add(t_idx)
    in_idx = [_column_index(names, c, source, "inputs") for c in sel.inputs] if sel.inputs else []
    used.update(in_idx)
    if sel.outputs is None:
        out_idx = [i for i in range(len(names)) if i not in used]
    else:
        out_idx = [_column_index(names, c, source, "outputs") for c in sel.outputs]
    if not out_idx:
        raise DemoFileError(f"{source}: no output columns are left (columns {names})")
    wanted = sorted(set(out_idx) | set(in_idx) | ({t_idx} if t_idx is not None else set()))
    bad = ~np.isfinite(table[:, wanted]).all(axis=1)
    if bad.any():
        r = int(np.flatnonzero(bad)[0])
        where = f"line {int(lines[r])}" if lines is not None else f"row {r + 1}"
        cols = [names[i] for i in wanted if not np.isfinite(table[r, i])]
        raise DemoFileError(f"{source}, {where}: missing, non-numeric or non-finite value in column(s) {cols}"
                            f" ({int(bad.sum())} such row(s) in all)")
    groups: list[tuple[np.ndarray, str]]
    if ids is None:
        groups = [(np.arange(table.shape[0]), source)]
    else:
        uniq, first = np.unique(ids, return_index=True)
        order = uniq[np.argsort(first)]
        groups = [(np.flatnonzero(ids == u), f"{source}[{id_name}={u}]") for u in order]
    out = []
    for rows, src in groups:
        y = table[np.ix_(rows, out_idx)]
        t = table[rows, t_idx] if t_idx is not None else None
        u = table[np.ix_(rows, in_idx)] if in_idx else None
        if y.shape[0] < 2:
            raise DemoFileError(f"{src}: a demonstration needs at least 2 samples, found {y.shape[0]}")
        if t is not None and not (np.diff(t) > 0).all():
            r = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
            where = f"line {int(lines[rows[r]])}" if lines is not None else f"row {r + 1}"
            raise DemoFileError(f"{src}, {where}: time column {names[t_idx]!r} does not increase "
                                f"({t[r - 1]:g} then {t[r]:g})")
        out.append(_Part(y, t, u, [names[i] for i in out_idx], None if t_idx is None else names[t_idx],
                    [names[i] for i in in_idx], src))
    return out


# ---------------------------------------------------------------------------------------------- formats
def _to_float(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return np.nan


def _read_csv(path: str, sel: _Selection, delimiter: str | None, header: bool):
    with open(path, newline="", encoding="utf-8-sig") as f:  # -sig: a byte-order mark (spreadsheets) is not a name
        text = f.read()
    if not text.strip():
        raise DemoFileError(f"{path}: the file is empty")
    if delimiter is None:
        try:
            delimiter = csv.Sniffer().sniff(text.split("\n", 1)[0], delimiters=",;\t ").delimiter
        except csv.Error:
            delimiter = ","
    reader = csv.reader(text.splitlines(), delimiter=delimiter, skipinitialspace=True)
    rows, lines, names = [], [], None
    for row in reader:
        if not row or all(not c.strip() for c in row) or row[0].lstrip().startswith("#"):
            continue
        if names is None:
            if header:
                names = [c.strip() for c in row]
                continue
            names = [str(i) for i in range(len(row))]
        rows.append(row)
        lines.append(reader.line_num)
    if names is None or not rows:
        raise DemoFileError(f"{path}: the file has no data rows")
    id_idx = _column_index(names, sel.demo_id, path, "demo_id") if sel.demo_id is not None else None
    for row, line in zip(rows, lines):
        if len(row) != len(names):
            raise DemoFileError(f"{path}, line {line}: {len(row)} fields, but the header has {len(names)}")
    cells = np.char.strip(np.array(rows, dtype=str).reshape(len(rows), len(names)))
    ids = cells[:, id_idx].copy() if id_idx is not None else None
    if id_idx is not None:
        cells[:, id_idx] = "nan"  # not a number column: never read as one
    try:
        table = cells.astype(float)
    except ValueError:  # empty or non-numeric cells stay NaN: reported (file and line) only when their column is used
        table = np.array([[_to_float(c) for c in row] for row in cells]).reshape(cells.shape)
    return _split_table(table, names, sel, path, np.asarray(lines), ids)


def _npz_names(data, key_names: str | None, n_cols: int, path: str) -> list[str]:
    if key_names is not None and key_names in data:
        names = [str(n) for n in np.asarray(data[key_names]).ravel()]
        if len(names) != n_cols:
            raise DemoFileError(f"{path}: {key_names!r} has {len(names)} names for {n_cols} columns")
        return names
    return [str(i) for i in range(n_cols)]


def _read_npz(path: str, sel: _Selection, key: str | None):
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except Exception as exc:  # zipfile / format errors of every kind
        raise DemoFileError(f"{path}: not a readable .npz file ({exc})") from exc
    if not data:
        raise DemoFileError(f"{path}: the archive holds no arrays")
    meta = {"lengths", "columns"}
    arrays = {k: v for k, v in data.items() if k not in meta}
    if key is not None:
        if key not in arrays:
            raise DemoFileError(f"{path}: no array {key!r}; the arrays are {sorted(arrays)}")
        arrays = {key: arrays[key]}
    out = []
    if "lengths" in data:
        if len(arrays) != 1:
            raise DemoFileError(f"{path}: with 'lengths', give the one stacked array with key= (arrays: "
                                f"{sorted(arrays)})")
        (name, stacked), = arrays.items()
        stacked = np.asarray(stacked, dtype=float)
        if stacked.ndim == 1:
            stacked = stacked[:, None]
        lengths = np.asarray(data["lengths"]).ravel()
        if not np.issubdtype(lengths.dtype, np.integer) or (lengths < 1).any() or lengths.sum() != stacked.shape[0]:
            raise DemoFileError(f"{path}: 'lengths' must be positive integers summing to the {stacked.shape[0]} "
                                f"rows of {name!r}, got {lengths.tolist()}")
        names = _npz_names(data, "columns", stacked.shape[1], path)
        starts = np.r_[0, np.cumsum(lengths)]
        for k in range(lengths.size):
            block = stacked[starts[k]:starts[k + 1]]
            out += _split_table(block, names, sel, f"{path}[{name}, demonstration {k + 1}]", None)
        return out
    for name in sorted(arrays, key=_natural_key):
        arr = np.asarray(arrays[name], dtype=float)
        if arr.ndim == 1:
            arr = arr[:, None]
        if arr.ndim != 2:
            raise DemoFileError(f"{path}: array {name!r} must be 2-D (n_points, n_columns), got shape {arr.shape}")
        names = _npz_names(data, "columns", arr.shape[1], path)
        out += _split_table(arr, names, sel, f"{path}[{name}]", None)
    return out


_ORIENTATIONS = ("columns", "rows")


def _mat_variables(mat: dict) -> list[str]:
    return sorted(k for k in mat if not k.startswith("__"))


def _mat_cells(path: str, mat: dict, variable: str | None) -> tuple[str, np.ndarray]:
    """The cell array of demonstrations: ``variable``, or by default 'demos', else the file's only cell array."""
    names = _mat_variables(mat)
    if variable is None:
        cells = [k for k in names if mat[k].dtype == object]
        if "demos" in mat:
            variable = "demos"
        elif len(cells) == 1:
            variable = cells[0]
        else:
            raise DemoFileError(f"{path}: no variable 'demos' and {len(cells)} cell arrays {cells}: name the cell "
                                f"array of demonstrations with variable= (the variables are {names})")
    elif variable not in mat:
        raise DemoFileError(f"{path}: no variable {variable!r}; the variables are {names}")
    value = mat[variable]
    if value.dtype != object or value.size == 0:
        raise DemoFileError(f"{path}: variable {variable!r} must be a non-empty cell array with one matrix (or "
                            f"struct) per demonstration, got a {'x'.join(map(str, value.shape))} {value.dtype} array")
    return variable, value


def _mat_sample_time(path: str, mat: dict, dt: str) -> float:
    """The sample time held by the variable ``dt`` of a .mat file."""
    if dt not in mat:
        raise DemoFileError(f"{path}: no variable {dt!r} (dt); the variables are {_mat_variables(mat)}")
    value = np.asarray(mat[dt])
    if value.dtype.kind not in "iuf" or value.size != 1 or not np.isfinite(value).all() or not value.ravel()[0] > 0:
        raise DemoFileError(f"{path}: variable {dt!r} (dt) must hold one positive sample time in seconds, got a "
                            f"{'x'.join(map(str, value.shape))} {value.dtype} array"
                            + (f" = {value.ravel()[0]!r}" if value.size == 1 else ""))
    return float(value.ravel()[0])


def _read_mat(path: str, sel: _Selection, field: str, variable: str | None, orientation: str):
    from scipy.io import loadmat

    try:
        mat = loadmat(path)
    except Exception as exc:  # scipy raises several kinds for a malformed file
        raise DemoFileError(f"{path}: not a readable .mat file ({exc})") from exc
    variable, cells = _mat_cells(path, mat, variable)
    if isinstance(sel.dt, str):
        sel = _Selection(sel.time, sel.inputs, sel.outputs, sel.demo_id, _mat_sample_time(path, mat, sel.dt))
    out = []
    for i, cell in enumerate(cells.ravel(order="F")):  # MATLAB's linear order of a cell array
        src = f"{path}[{variable}{{{i + 1}}}]"
        if cell.dtype.names is not None:  # a struct: its field (the letters' layout)
            if field not in cell.dtype.names:
                raise DemoFileError(f"{src}: no field {field!r}; the fields are {list(cell.dtype.names)}")
            arr, prefix = cell[field][0][0], field
        else:
            arr, prefix = cell, variable
        if arr.dtype.kind not in "iuf" or arr.ndim != 2:
            raise DemoFileError(f"{src}: expected a numeric matrix (channels x samples, or samples x channels with "
                                f"orientation='rows'), got a {'x'.join(map(str, arr.shape))} {arr.dtype} array")
        arr = np.asarray(arr, dtype=float)
        arr = arr.T if orientation == "columns" else arr
        names = [f"{prefix}{k}" for k in range(arr.shape[1])]
        out += _with_sample_time(_split_table(arr, names, sel, src, None), sel.dt)
    return out


# ---------------------------------------------------------------------------------------------- ROS 2 bags
_BAG_TYPES = {"geometry_msgs/msg/PoseStamped": "pose", "tf2_msgs/msg/TFMessage": "tf",
              "sensor_msgs/msg/JointState": "joints"}
_POSE_NAMES = ["x", "y", "z", "qw", "qx", "qy", "qz"]


def _is_bag(p: str) -> bool:
    """A rosbag2 folder (its ``metadata.yaml``), or a ``.mcap`` / ``.db3`` file inside one."""
    if os.path.isdir(p):
        return os.path.isfile(os.path.join(p, "metadata.yaml"))
    return p.lower().endswith((".mcap", ".db3")) and os.path.isfile(os.path.join(os.path.dirname(p) or ".",
                                                                                 "metadata.yaml"))


def _stamp(header) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def _bag_options(topic, child_frame, forward_kinematics, split_topic, joint_names) -> _BagOptions:
    """:func:`read_demos`' bag arguments, checked."""
    if forward_kinematics is not None and not callable(forward_kinematics):
        raise TypeError(f"forward_kinematics must be a callable q -> outputs, got {type(forward_kinematics).__name__}")
    for name, value in (("topic", topic), ("child_frame", child_frame), ("split_topic", split_topic)):
        if value is not None and not isinstance(value, str):
            raise TypeError(f"{name} must be a str, got {type(value).__name__}")
    return _BagOptions(topic, child_frame, forward_kinematics, split_topic,
                       None if joint_names is None else tuple(joint_names))


def _read_bag(path: str, bag: _BagOptions) -> list[_Part]:
    """The demonstrations of one ROS 2 bag: one, or one per segment between the messages of ``split_topic``.

    Read with the ``rosbags`` package (no ROS install), MCAP or SQLite storage. ``geometry_msgs/PoseStamped`` and
    ``tf2_msgs/TFMessage`` (the transforms whose ``child_frame_id`` is ``child_frame``) give the outputs ``x, y, z,
    qw, qx, qy, qz`` (w first); ``sensor_msgs/JointState`` gives ``forward_kinematics(q)`` of the joint positions
    in the order of ``joint_names`` (or of the message), named ``fk0, fk1, ...``: gmrgp knows no robot. Times are
    the header stamps, from each demonstration's first sample.
    """
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:
        raise ImportError(f"reading ROS 2 bags needs rosbags (pip install 'gmrgp[rosbag]'): {exc}") from None
    folder = path if os.path.isdir(path) else os.path.dirname(path)
    try:
        reader = AnyReader([_Path(folder)], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags' own errors (a damaged or foreign file) name no file: ours does
        raise DemoFileError(f"{folder}: not a readable ROS 2 bag ({type(exc).__name__}: {exc})") from None
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        if bag.topic is None or bag.topic not in topics:
            listed = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items()))
            raise DemoFileError(f"{folder}: topic {bag.topic!r} is not in the bag; topics: {listed}")
        kind = _BAG_TYPES.get(topics[bag.topic])
        if kind is None:
            raise DemoFileError(f"{folder}: topic {bag.topic!r} carries {topics[bag.topic]}; read_demos reads "
                                f"{', '.join(_BAG_TYPES)}")
        if kind == "tf" and bag.child_frame is None:
            raise ValueError("child_frame is required to read transforms (the frame whose pose is demonstrated)")
        if kind == "joints" and bag.forward_kinematics is None:
            raise ValueError("forward_kinematics is required to read sensor_msgs/JointState: a callable joint "
                             "positions (n_joints,) -> outputs (d,), since gmrgp knows no robot")
        if bag.split_topic is not None and bag.split_topic not in topics:
            raise DemoFileError(f"{folder}: split_topic {bag.split_topic!r} is not in the bag")
        times, rows, splits = _bag_rows(reader, bag, kind, folder)
    finally:
        reader.close()
    if not rows:
        what = f" with child frame {bag.child_frame!r}" if kind == "tf" else ""
        raise DemoFileError(f"{folder}: no message on {bag.topic!r}{what}")
    try:
        y = np.array(rows, dtype=float)
    except ValueError:
        raise DemoFileError(f"{folder}: forward_kinematics returned outputs of different sizes") from None
    if y.ndim != 2 or not np.all(np.isfinite(y)):
        raise DemoFileError(f"{folder}: a message on {bag.topic!r} holds a non-finite value")
    t = np.array(times)
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    names = _POSE_NAMES if kind != "joints" else [f"fk{i}" for i in range(y.shape[1])]
    edges = [-np.inf] + sorted(splits) + [np.inf]
    parts = []
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:])):
        inside = (t >= a) & (t < b)
        if inside.sum() < 2:
            continue
        source = folder if len(edges) == 2 else f"{folder}[{bag.split_topic} segment {i}]"
        parts.append(_Part(y[inside], t[inside] - t[inside][0], None, list(names), "t", [], source))
    if not parts:
        raise DemoFileError(f"{folder}: no segment of {bag.topic!r} holds two samples")
    return parts


def _bag_rows(reader, bag: _BagOptions, kind: str, folder: str) -> tuple[list, list, list]:
    """The stamps and output rows of ``bag.topic``'s messages, and the stamps of ``bag.split_topic``'s."""
    times, rows, splits = [], [], []
    wanted = [c for c in reader.connections if c.topic in (bag.topic, bag.split_topic)]
    for connection, stamp, raw in reader.messages(connections=wanted):
        if connection.topic == bag.split_topic:
            splits.append(1e-9 * stamp)
            continue
        msg = reader.deserialize(raw, connection.msgtype)
        if kind == "pose":
            p, o = msg.pose.position, msg.pose.orientation
            times.append(_stamp(msg.header))
            rows.append([p.x, p.y, p.z, o.w, o.x, o.y, o.z])
        elif kind == "tf":
            for tr in msg.transforms:
                if tr.child_frame_id == bag.child_frame:
                    p, o = tr.transform.translation, tr.transform.rotation
                    times.append(_stamp(tr.header))
                    rows.append([p.x, p.y, p.z, o.w, o.x, o.y, o.z])
        else:
            names = list(msg.name)
            order = names if bag.joint_names is None else list(bag.joint_names)
            missing = [n for n in order if n not in names]
            if missing:
                raise DemoFileError(f"{folder}: JointState on {bag.topic!r} lacks joints {missing}")
            q = np.asarray(msg.position, float)[[names.index(n) for n in order]]
            times.append(_stamp(msg.header))
            rows.append(np.asarray(bag.forward_kinematics(q), float).ravel())
    return times, rows, splits


@dataclass(frozen=True)
class _BagOptions:
    topic: str | None = None
    child_frame: str | None = None
    forward_kinematics: object = None
    split_topic: str | None = None
    joint_names: tuple | None = None


def _with_sample_time(parts: list[_Part], dt: float | None) -> list[_Part]:
    """Parts with times ``dt · (0, 1, ...)`` when a sample time is given (a time column and dt exclude each
    other)."""
    if dt is None:
        return parts
    for q in parts:
        if q.t is not None:
            raise DemoFileError(f"{q.source}: both a time column {q.time_name!r} and a sample time dt are given; "
                                "pass time=None to use dt, or leave dt out")
    return [q._replace(t=dt * np.arange(q.y.shape[0]), time_name="t") for q in parts]


def _read_file(f: str, sel: _Selection, delimiter: str | None, header: bool, key: str | None,
               field: str, variable: str | None = None, orientation: str = "columns",
               bag: _BagOptions | None = None) -> list[_Part]:
    """The demonstrations of one file, by the reader of its extension."""
    if _is_bag(f):
        return _read_bag(f, bag or _BagOptions())
    ext = os.path.splitext(f)[1].lower()
    if ext not in _EXTENSIONS:
        raise DemoFileError(f"{f}: unknown extension {ext!r}; read_demos reads {', '.join(_EXTENSIONS)}")
    if sel.demo_id is not None and ext != ".csv":
        raise ValueError(f"demo_id applies to CSV files only, got {f}")
    if os.path.getsize(f) == 0:
        raise DemoFileError(f"{f}: the file is empty")
    if isinstance(sel.dt, str) and ext != ".mat":
        raise ValueError(f"dt={sel.dt!r} names a variable of a .mat file; {f} is not one: give dt as a number")
    if ext == ".csv":
        return _with_sample_time(_read_csv(f, sel, delimiter, header), sel.dt)
    if ext == ".npz":
        return _with_sample_time(_read_npz(f, sel, key), sel.dt)
    return _read_mat(f, sel, field, variable, orientation)


def _describe_part(q: _Part) -> str:
    time_part = f", time {q.time_name!r}" if q.time_name is not None else ", no time"
    return f"{q.source}: {len(q.output_names)} outputs {q.output_names}{time_part}, inputs {q.input_names}"


def _check_same_columns(parts: list[_Part]) -> None:
    """Every demonstration has the columns of the first (outputs, inputs, and a time or none)."""
    first = parts[0]
    for p in parts[1:]:
        if p.output_names != first.output_names or p.input_names != first.input_names or \
                (p.t is None) != (first.t is None):
            raise DemoFileError(f"demonstrations have different columns (mixed dimensions): {_describe_part(first)}; "
                                f"{_describe_part(p)}")


def _check_options(header, delimiter, key, field, variable=None, orientation="columns", dt=None) -> None:
    """The types and values of :func:`read_demos`' format options."""
    if variable is not None and not isinstance(variable, str):
        raise TypeError(f"variable must be a str, got {type(variable).__name__}")
    if not isinstance(orientation, str):
        raise TypeError(f"orientation must be a str, got {type(orientation).__name__}")
    if orientation not in _ORIENTATIONS:
        raise ValueError(f"orientation must be 'columns' (each column of a matrix is a sample) or 'rows', got "
                         f"{orientation!r}")
    if dt is not None and not isinstance(dt, str):
        real(dt, "dt", low=0.0, low_open=True)
    if not isinstance(header, bool):
        raise TypeError(f"header must be a bool, got {type(header).__name__}")
    for name, value in (("delimiter", delimiter), ("key", key)):
        if value is not None and not isinstance(value, str):
            raise TypeError(f"{name} must be a str, got {type(value).__name__}")
    if not isinstance(field, str):
        raise TypeError(f"field must be a str, got {type(field).__name__}")


# ---------------------------------------------------------------------------------------------- public reader
def read_demos(path: str | os.PathLike | Sequence[str | os.PathLike], *, time: Column | None = "auto",
               outputs: Column | Sequence[Column] | None = None, inputs: Column | Sequence[Column] | None = None,
               demo_id: Column | None = None, delimiter: str | None = None, header: bool = True, key: str | None = None,
               field: str = "pos", variable: str | None = None, orientation: str = "columns",
               dt: float | str | None = None, topic: str | None = None, child_frame: str | None = None,
               forward_kinematics=None, split_topic: str | None = None, joint_names=None) -> Demonstrations:
    """Read demonstrations from CSV, NPZ or ``.mat`` files, or ROS 2 bags.

    Formats (chosen by the file extension):

    - **CSV**: one file per demonstration, or one file holding several with a demonstration-id column
      (``demo_id``; rows keep their file order, demonstrations the order of their first row). The first row is a
      header of column names (``header=False``: columns are named "0", "1", ...). Blank lines and lines starting
      with ``#`` are skipped; the delimiter (``,``, ``;``, tab or space) is detected unless given.
    - **NPZ**: one 2-D array (n_points, n_columns) per demonstration, in the natural order of their keys
      (``arr_2`` before ``arr_10``); or one stacked array plus an integer array ``lengths`` splitting its rows.
      An optional string array ``columns`` names the columns (else "0", "1", ...).
    - **MAT**: a cell array (``variable``; default ``demos``, else the file's only cell array) with one matrix per
      demonstration, e.g. a KUKA recording ``data``, an (N, 1) cell of 6 × T arrays (positions and velocities):
      ``read_demos("kuka.mat", variable="data", outputs=[0, 1, 2], dt="dt")``. By default (``orientation=
      "columns"``) each column of a matrix is one sample and its rows are the channels, named ``data0``,
      ``data1``, ... (select them by position or by name with ``outputs``, ``time`` and ``inputs`` as for CSV
      columns); ``orientation="rows"`` for samples × channels. A cell may also be a struct, whose ``field`` is the
      matrix: the layout of the 2-D handwritten letters (``demos{i}.pos``, 2 × 200; channels ``pos0``,
      ``pos1``).
    - **ROS 2 bags** (``gmrgp[rosbag]``): ``topic``'s PoseStamped, TF (``child_frame``) or JointState (through
      ``forward_kinematics``, in ``joint_names`` order) as x, y, z, qw, qx, qy, qz or fk0...; per bag or
      ``split_topic``.

    Parameters
    ----------
    path : str, path-like, or sequence of them
        A file, a directory (every .csv/.npz/.mat file in it, in natural order), a glob pattern, or a list.
    time : str, int or None
        The time column (name or position). "auto" (default): a column named "t" or "time" (any case) if there
        is one; None: no time column.
    outputs : str, int or sequence of them, optional
        The output columns (default: every column that is not time, an input or the demonstration id).
    inputs : str, int or sequence of them, optional
        Extra input columns besides time.
    demo_id : str or int, optional
        Column holding a demonstration id (CSV only; any text).
    delimiter : str, optional
        CSV delimiter (default: detected from the first line).
    header : bool
        Whether CSV files start with a header row.
    key : str, optional
        NPZ: read only this array (needed with ``lengths`` when the archive holds several arrays).
    field : str
        MAT: the struct field to read (cells that are structs).
    variable : str, optional
        MAT: the cell array of demonstrations (default: ``demos``, else the file's only cell array).
    orientation : {"columns", "rows"}
        MAT: "columns" when each column of a matrix is a sample (MATLAB's channels × samples), "rows" otherwise.
    dt : float or str, optional
        Sample time in seconds (files without a time column; pass ``time=None`` if they have one), or the name of
        the ``.mat`` variable holding it: then the times of every demonstration are ``dt · (0, 1, ..., n − 1)``,
        named ``"t"``.

    Returns
    -------
    Demonstrations

    Raises
    ------
    DemoFileError
        (a ValueError) for a missing or empty file, an unknown extension, a missing column or ``.mat`` variable
        (the message names the file and lists the available ones), a cell that is not a numeric matrix (named as
        ``file[variable{k}]``), a ``dt`` variable that is not one positive number, demonstrations of different
        dimensions, or a missing or non-finite value (the
        message gives the file and its line, counting from 1, or the row of the array).
    """
    _check_options(header, delimiter, key, field, variable, orientation, dt)
    sel = _Selection(time=time, inputs=_as_columns(inputs, "inputs"), outputs=_as_columns(outputs, "outputs"),
                     demo_id=demo_id, dt=None if dt is None else dt if isinstance(dt, str) else float(dt))
    if time != "auto" and time is not None:
        _as_columns(time, "time")
    bag = _bag_options(topic, child_frame, forward_kinematics, split_topic, joint_names)
    return _demonstrations([p for f in _expand_paths(path)
                            for p in _read_file(f, sel, delimiter, header, key, field, variable, orientation, bag)])


def _demonstrations(parts: list[_Part]) -> Demonstrations:
    """The :class:`Demonstrations` of the parts read (the same columns in every one)."""
    _check_same_columns(parts)
    first = parts[0]
    return Demonstrations(
        demos=[p.y for p in parts],
        times=[p.t for p in parts] if first.t is not None else None,
        inputs=[p.u for p in parts] if first.input_names else None,
        output_names=tuple(first.output_names),
        input_names=tuple(first.input_names),
        time_name=first.time_name,
        sources=tuple(p.source for p in parts),
    )
