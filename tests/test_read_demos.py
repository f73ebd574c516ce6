
import numpy as np
import pytest
from conftest import kuka_like, letter_b_path
from scipy.io import savemat

import gmrgp
from gmrgp.data.readers import DemoFileError


def _demos(lengths=(50, 60, 55), n_outputs=2, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.standard_normal((n, n_outputs)).cumsum(0) for n in lengths]


def _write_csv(path, header, rows, delimiter=","):
    with open(path, "w") as f:
        f.write(delimiter.join(header) + "\n")
        for r in rows:
            f.write(delimiter.join(str(v) for v in r) + "\n")


def test_csv_one_file_per_demo_list_dir_and_glob(tmp_path):
    demos = _demos()
    for k, d in enumerate(demos):
        t = 0.02 * np.arange(len(d))
        _write_csv(tmp_path / f"demo{k + 1}.csv", ["time", "x", "y"], np.column_stack([t, d]).tolist())
    paths = [tmp_path / f"demo{k + 1}.csv" for k in range(3)]
    for source in (paths, tmp_path, str(tmp_path / "demo*.csv")):
        got = gmrgp.read_demos(source)
        assert got.n_demos == 3 and got.output_names == ("x", "y") and got.time_name == "time"
        for d, g, t in zip(demos, got.demos, got.times):
            np.testing.assert_array_equal(g, d)  # repr(float) round-trips exactly
            np.testing.assert_allclose(t, 0.02 * np.arange(len(d)))
        assert got.sources[0].endswith("demo1.csv")
    # select columns by name: only y as output
    got = gmrgp.read_demos(paths, outputs="y")
    assert got.output_names == ("y",) and got.demos[1].shape == (60, 1)
    np.testing.assert_array_equal(got.demos[1][:, 0], demos[1][:, 1])


def test_csv_natural_order_of_files(tmp_path):
    for k in (1, 2, 10):
        _write_csv(tmp_path / f"d{k}.csv", ["a"], [[k], [k]])
    got = gmrgp.read_demos(tmp_path)
    assert [d[0, 0] for d in got.demos] == [1, 2, 10]


def test_csv_demo_id_column_and_inputs(tmp_path):
    demos = _demos((20, 30))
    rows = []
    for k, d in enumerate(demos):
        for i, (a, b) in enumerate(d):
            rows.append([f"run{k}", i * 0.1, 2.0 * i, a, b])
    _write_csv(tmp_path / "all.csv", ["run", "t", "phase", "px", "py"], rows, delimiter=";")
    got = gmrgp.read_demos(tmp_path / "all.csv", demo_id="run", inputs="phase", outputs=["px", "py"])
    assert got.n_demos == 2 and list(got.lengths) == [20, 30]
    assert got.input_names == ("phase",) and got.time_name == "t"
    np.testing.assert_array_equal(got.demos[1], demos[1])
    np.testing.assert_array_equal(got.inputs[0][:, 0], 2.0 * np.arange(20))
    assert got.sources[1].endswith("[run=run1]")
    # stacked for the models: time (mean of the resampled times) then the extra input
    x, y = got.to_xy(n_points=25)
    assert x.shape == (50, 2) and y.shape == (50, 2)
    np.testing.assert_array_equal(y[:25], gmrgp.resample_demos([demos[0]], 25)[0])


def test_to_xy_equal_lengths_matches_stack_demos(tmp_path):
    demos = gmrgp.make_letter_b(3, 40, random_state=0)
    np.savez(tmp_path / "b.npz", *demos)
    got = gmrgp.read_demos(tmp_path / "b.npz")
    assert got.times is None and got.output_names == ("0", "1")
    x, y = got.to_xy()
    x_ref, y_ref = gmrgp.stack_demos(demos)
    np.testing.assert_array_equal(x, x_ref)
    np.testing.assert_array_equal(y, y_ref)
    x2, _ = got.to_xy(dt=0.5)
    np.testing.assert_allclose(x2[:40, 0], 0.5 * np.arange(1, 41))
    # unequal lengths: the median length by default
    np.savez(tmp_path / "u.npz", *_demos((30, 40, 70)))
    assert gmrgp.read_demos(tmp_path / "u.npz").to_xy()[1].shape == (3 * 40, 2)
    assert gmrgp.read_demos(tmp_path / "u.npz").resampled(11).lengths.tolist() == [11, 11, 11]


def test_npz_natural_key_order_and_stacked_with_lengths(tmp_path):
    demos = _demos((5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15), n_outputs=3)
    np.savez(tmp_path / "many.npz", **{f"demo{k}": d for k, d in enumerate(demos)})
    got = gmrgp.read_demos(tmp_path / "many.npz")
    assert [len(d) for d in got.demos] == [len(d) for d in demos]  # demo10 after demo9
    stacked = np.vstack([np.column_stack([np.arange(len(d)), d]) for d in demos])
    np.savez(tmp_path / "stacked.npz", data=stacked, lengths=np.array([len(d) for d in demos]),
             columns=np.array(["time", "a", "b", "c"]))
    got = gmrgp.read_demos(tmp_path / "stacked.npz")
    assert got.output_names == ("a", "b", "c") and got.time_name == "time"
    for d, g in zip(demos, got.demos):
        np.testing.assert_array_equal(g, d)
    np.savez(tmp_path / "badlen.npz", data=stacked, lengths=np.array([3, 4]))
    with pytest.raises(gmrgp.DemoFileError, match="lengths"):
        gmrgp.read_demos(tmp_path / "badlen.npz")


def test_mat_letter_layout(tmp_path):
    demos = gmrgp.make_letter_b(4, 30, random_state=2)
    cells = np.empty((1, 4), dtype=object)
    for i, d in enumerate(demos):
        cells[0, i] = {"pos": d.T, "vel": np.gradient(d, axis=0).T}
    savemat(tmp_path / "B.mat", {"demos": cells})
    got = gmrgp.read_demos(tmp_path / "B.mat")
    assert got.n_demos == 4 and got.output_names == ("pos0", "pos1")
    for d, g in zip(demos, got.demos):
        np.testing.assert_array_equal(g, d)
    vel = gmrgp.read_demos(tmp_path / "B.mat", field="vel")
    np.testing.assert_allclose(vel.demos[0], np.gradient(demos[0], axis=0))
    with pytest.raises(gmrgp.DemoFileError, match="no field 'acc'.*'pos', 'vel'"):
        gmrgp.read_demos(tmp_path / "B.mat", field="acc")


def test_real_letter_file(real_b_demos):
    got = gmrgp.read_demos(letter_b_path())
    assert got.n_demos >= 5 and got.n_outputs == 2
    for ref, g in zip(real_b_demos, got.demos):
        np.testing.assert_array_equal(g, ref)


def test_missing_column_names_the_available_ones(tmp_path):
    _write_csv(tmp_path / "a.csv", ["t", "x", "y"], [[0, 1, 2], [1, 2, 3]])
    with pytest.raises(gmrgp.DemoFileError, match=r"no column 'z' \(outputs\).*\['t', 'x', 'y'\]"):
        gmrgp.read_demos(tmp_path / "a.csv", outputs=["x", "z"])
    with pytest.raises(gmrgp.DemoFileError, match="no column 'id'"):
        gmrgp.read_demos(tmp_path / "a.csv", demo_id="id")
    with pytest.raises(gmrgp.DemoFileError, match="no column 'time'"):
        gmrgp.read_demos(tmp_path / "a.csv", time="time")


def test_nan_rows_give_file_and_line(tmp_path):
    _write_csv(tmp_path / "ok.csv", ["x", "y"], [[0, 1], [1, 2], [2, 3]])
    _write_csv(tmp_path / "bad.csv", ["x", "y"], [[0, 1], [1, 2], [2, "nan"], [3, ""]])
    with pytest.raises(gmrgp.DemoFileError, match=r"bad\.csv, line 4: .*\['y'\].*2 such row"):
        gmrgp.read_demos([tmp_path / "ok.csv", tmp_path / "bad.csv"])
    # a NaN in a column that is not read is harmless
    got = gmrgp.read_demos(tmp_path / "bad.csv", outputs="x")
    assert got.demos[0].shape == (4, 1)
    _write_csv(tmp_path / "text.csv", ["x"], [[0], ["abc"]])
    with pytest.raises(gmrgp.DemoFileError, match=r"text\.csv, line 3"):
        gmrgp.read_demos(tmp_path / "text.csv")
    arr = np.ones((5, 2))
    arr[3, 1] = np.nan
    np.savez(tmp_path / "n.npz", first=np.ones((4, 2)), second=arr)
    with pytest.raises(gmrgp.DemoFileError, match=r"n\.npz\[second\], row 4"):
        gmrgp.read_demos(tmp_path / "n.npz")


def test_mixed_dimensions(tmp_path):
    _write_csv(tmp_path / "a.csv", ["x", "y"], [[0, 1], [1, 2]])
    _write_csv(tmp_path / "b.csv", ["x", "y", "z"], [[0, 1, 2], [1, 2, 3]])
    with pytest.raises(gmrgp.DemoFileError, match="mixed dimensions.*a.csv: 2 outputs.*b.csv: 3 outputs"):
        gmrgp.read_demos([tmp_path / "a.csv", tmp_path / "b.csv"])
    np.savez(tmp_path / "m.npz", np.ones((4, 2)), np.ones((4, 3)))
    with pytest.raises(gmrgp.DemoFileError, match="mixed dimensions"):
        gmrgp.read_demos(tmp_path / "m.npz")


@pytest.mark.parametrize("name, content, match", [
    ("empty.csv", b"", "empty"),
    ("header.csv", b"x,y\n", "no data rows"),
    ("d.txt", b"1,2\n", "unknown extension '.txt'"),
    ("nothing.csv", None, "does not exist"),
    ("zz*.csv", None, "matches no file"),
    ("ragged.csv", b"x,y\n1,2\n3\n", "line 3: 1 fields"),
    ("back.csv", b"t,x\n0,1\n1,2\n0.5,3\n", "line 4: time column 't' does not increase"),
    ("junk.npz", b"not a zip", "not a readable .npz"),
], ids=["empty", "header only", "unknown extension", "missing", "glob without match", "ragged row",
        "time backwards", "not a zip"])
def test_empty_unknown_and_malformed_files(tmp_path, name, content, match):
    if content is not None:
        (tmp_path / name).write_bytes(content)
    with pytest.raises(gmrgp.DemoFileError, match=match):
        gmrgp.read_demos(str(tmp_path / name))


def test_argument_types(tmp_path):
    _write_csv(tmp_path / "a.csv", ["x", "y"], [[0, 1], [1, 2]])
    with pytest.raises(TypeError, match="path"):
        gmrgp.read_demos(3)
    with pytest.raises(TypeError, match="outputs"):
        gmrgp.read_demos(tmp_path / "a.csv", outputs=1.5)
    with pytest.raises(TypeError, match="header"):
        gmrgp.read_demos(tmp_path / "a.csv", header="yes")
    with pytest.raises(ValueError, match="n_points"):
        gmrgp.read_demos(tmp_path / "a.csv").to_xy(n_points=1)
    with pytest.raises(TypeError, match="n_points"):
        gmrgp.read_demos(tmp_path / "a.csv").to_xy(n_points=2.5)


def test_csv_without_header_with_bom_and_comments(tmp_path):
    (tmp_path / "bom.csv").write_bytes("\ufeffTime,x\n# a comment\n0,1\n\n0.5,2\n".encode())
    got = gmrgp.read_demos(tmp_path / "bom.csv")
    assert got.time_name == "Time" and got.output_names == ("x",)
    np.testing.assert_array_equal(got.times[0], [0.0, 0.5])
    (tmp_path / "plain.csv").write_text("1 2 3\n4 5 6\n")
    got = gmrgp.read_demos(tmp_path / "plain.csv", header=False, time=0, outputs=[2])
    assert got.output_names == ("2",) and got.time_name == "0"
    np.testing.assert_array_equal(got.demos[0][:, 0], [3.0, 6.0])
    with pytest.raises(gmrgp.DemoFileError, match="column 5 .* out of range"):
        gmrgp.read_demos(tmp_path / "plain.csv", header=False, outputs=5)


def test_kuka_cell_array_orientation_and_errors_name_the_file_and_the_variable(tmp_path):
    cells, dt = kuka_like(tmp_path / "k.mat", n_demos=3)
    rows = np.empty((3, 1), dtype=object)
    for k in range(3):
        rows[k, 0] = cells[k, 0].T
    other = np.empty((2, 1), dtype=object)
    other[0, 0], other[1, 0] = np.ones((2, 2)), np.zeros((2, 2))
    savemat(tmp_path / "rows.mat", {"data": rows, "period": np.array([[0.01]]), "other": other})
    by_rows = gmrgp.read_demos(tmp_path / "rows.mat", variable="data", orientation="rows", outputs=[3, 4, 5],
                               dt="period")
    by_cols = gmrgp.read_demos(tmp_path / "k.mat", outputs=["data3", "data4", "data5"], dt=0.01)  # the only cell
    for a, b, cell in zip(by_rows, by_cols, cells[:, 0]):
        np.testing.assert_array_equal(a, cell[3:].T)
        np.testing.assert_array_equal(b, a)
    np.testing.assert_allclose(by_rows.times[2], by_cols.times[2])
    # a time channel instead of dt
    t_cells = np.empty((2, 1), dtype=object)
    for k in range(2):
        t_cells[k, 0] = np.vstack([0.5 * np.arange(10), np.arange(10.0) ** 2])
    savemat(tmp_path / "t.mat", {"data": t_cells})
    got = gmrgp.read_demos(tmp_path / "t.mat", time=0)
    np.testing.assert_array_equal(got.times[1], 0.5 * np.arange(10))
    assert got.output_names == ("data1",)
    bad = {"num": np.ones((3, 4)), "cells": np.empty((1, 1), dtype=object), "dt": np.array([0.1, 0.2])}
    bad["cells"][0, 0] = np.array(["text"])
    savemat(tmp_path / "bad.mat", bad)
    f = str(tmp_path / "bad.mat")
    for kwargs, message in [
        ({"variable": "data"}, r"bad\.mat: no variable 'data'; the variables are \['cells', 'dt', 'num'\]"),
        ({"variable": "num"}, r"bad\.mat: variable 'num' must be a non-empty cell array.*3x4 float64"),
        ({"variable": "cells"}, r"bad\.mat\[cells\{1\}\]: expected a numeric matrix"),
        ({"variable": "cells", "dt": "dt"}, r"bad\.mat: variable 'dt' \(dt\) must hold one positive sample time"),
        ({"variable": "cells", "dt": "tau"}, r"bad\.mat: no variable 'tau' \(dt\)"),
    ]:
        with pytest.raises(DemoFileError, match=message):
            gmrgp.read_demos(f, **kwargs)
    with pytest.raises(DemoFileError, match=r"no variable 'demos' and 2 cell arrays.*variable="):
        gmrgp.read_demos(tmp_path / "rows.mat")
    with pytest.raises(DemoFileError, match=r"both a time column 'data0' and a sample time dt"):
        gmrgp.read_demos(tmp_path / "t.mat", time=0, dt=0.1)
    with pytest.raises(ValueError, match="orientation must be 'columns'"):
        gmrgp.read_demos(tmp_path / "k.mat", orientation="cols")
    np.savez(tmp_path / "a.npz", np.ones((5, 2)))
    with pytest.raises(ValueError, match=r"dt='dt' names a variable of a \.mat file"):
        gmrgp.read_demos(tmp_path / "a.npz", dt="dt")


def test_demonstrations_and_alignment_are_sequences_with_short_reprs(tmp_path):
    kuka_like(tmp_path / "k.mat", n_demos=4)
    demos = gmrgp.read_demos(tmp_path / "k.mat", outputs=[0, 1, 2], dt="dt")
    assert len(demos) == 4 and [d.shape for d in demos] == [d.shape for d in demos.demos]
    assert demos[-1] is demos.demos[3] and list(demos)[1] is demos.demos[1]
    part = demos[1:3]
    assert isinstance(part, gmrgp.Demonstrations) and part.sources == demos.sources[1:3]
    assert part.times[0] is demos.times[1] and demos[[0, 2]].demos[1] is demos.demos[2]
    assert "4 demonstrations" in repr(demos) and "time 't' 0.." in repr(demos) and len(repr(demos)) < 300
    aligned = gmrgp.align_demos(demos, "dtw")
    assert len(aligned) == 4 and all(a.shape == aligned[0].shape for a in aligned)
    sub = aligned[:2]
    assert isinstance(sub, gmrgp.Alignment) and len(sub.paths) == 2 and sub.distances.shape == (2,)
    np.testing.assert_array_equal(sub[1], aligned.demos[1])
    assert "method='dtw'" in repr(aligned) and len(repr(aligned)) < 300
    # what takes a sequence of arrays takes them
    np.testing.assert_array_equal(gmrgp.stack_demos(aligned)[1], gmrgp.stack_demos(aligned.demos)[1])
    with pytest.raises(TypeError, match="index must be"):
        demos["a"]

