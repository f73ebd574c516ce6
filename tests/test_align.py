import numpy as np
import pytest
from scipy.interpolate import make_interp_spline

import gmrgp
from gmrgp.data import align as align_module

needs_dtaidistance = pytest.mark.skipif(align_module._dtaidistance() is None, reason="dtaidistance not installed")


def _brute_dtw(a, b):
    """Textbook DTW, one cell at a time: sqrt of the least sum of squared distances along a path."""
    n, m = len(a), len(b)
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            acc[i, j] = np.sum((a[i - 1] - b[j - 1]) ** 2) + min(acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
    return np.sqrt(acc[n, m])


def _check_path(path, n, m):
    assert tuple(path[0]) == (0, 0) and tuple(path[-1]) == (n - 1, m - 1)
    steps = np.diff(path, axis=0)
    assert {tuple(s) for s in steps} <= {(1, 1), (1, 0), (0, 1)}


@pytest.mark.parametrize("backend", ["numpy", pytest.param("dtaidistance", marks=needs_dtaidistance)])
def test_dtw_matches_textbook_recurrence(backend):
    rng = np.random.default_rng(0)
    for n, m, d in [(12, 17, 3), (20, 9, 2), (1, 6, 1), (15, 15, 4)]:
        a, b = rng.standard_normal((n, d)), rng.standard_normal((m, d))
        dist, path = gmrgp.dtw(a, b, backend=backend)
        np.testing.assert_allclose(dist, _brute_dtw(a, b), rtol=1e-12)
        _check_path(path, n, m)
        # the path realises the distance
        np.testing.assert_allclose(np.sqrt(((a[path[:, 0]] - b[path[:, 1]]) ** 2).sum()), dist, rtol=1e-12)


@needs_dtaidistance
def test_numpy_fallback_agrees_with_dtaidistance():
    rng = np.random.default_rng(1)
    for n, m, window in [(40, 55, None), (80, 80, None), (60, 45, 6), (30, 30, 1), (200, 170, 40)]:
        a, b = rng.standard_normal((n, 3)).cumsum(0), rng.standard_normal((m, 3)).cumsum(0)
        d_lib, p_lib = gmrgp.dtw(a, b, window=window, backend="dtaidistance")
        d_np, p_np = gmrgp.dtw(a, b, window=window, backend="numpy")
        np.testing.assert_allclose(d_np, d_lib, rtol=1e-10)
        np.testing.assert_array_equal(p_np, p_lib)
        if window is not None:
            assert (np.abs(p_np[:, 0] - p_np[:, 1]) < window + abs(n - m)).all()


def test_window_without_a_path_is_reported():
    a, b = np.zeros((10, 1)), np.zeros((3, 1))
    assert np.isfinite(gmrgp.dtw(a, b, window=1, backend="numpy")[0])  # the band widens by the length difference
    with pytest.raises(ValueError, match="window"):
        gmrgp.dtw(a, b, window=0)


def _known_warp(n_ref=200, n=170, seed=3):
    ref = gmrgp.make_letter_b(1, n_ref, random_state=seed)[0]
    u = np.linspace(0.0, 1.0, n)
    w = (n_ref - 1) * (u + 0.15 * np.sin(np.pi * u) * np.cos(np.pi * u))  # monotone: w' ∝ 1 + 0.15π cos(2πu)
    return ref, make_interp_spline(np.arange(n_ref), ref, k=3)(w), w


@pytest.mark.parametrize("backend", ["numpy", pytest.param("dtaidistance", marks=needs_dtaidistance)])
@pytest.mark.parametrize("n", [150, 240])
def test_dtw_recovers_a_known_time_warp(backend, n):
    ref, demo, w = _known_warp(n=n)
    al = gmrgp.align_demos([demo, ref], reference=1, backend=backend)
    assert al.reference == 1 and al.backend == backend
    path = al.paths[0]
    _check_path(path, n, len(ref))
    # every sample of the warped demonstration is matched within two reference samples of its true time
    assert np.abs(path[:, 1] - w[path[:, 0]]).max() <= 2.0
    # and the aligned demonstration lies on the reference (resampling alone does not undo the warp)
    step = np.linalg.norm(np.diff(ref, axis=0), axis=1).max()
    assert np.abs(al.demos[0] - ref).max() < 2 * step
    plain = gmrgp.align_demos([demo, ref], "resample", n_points=len(ref))
    assert np.abs(plain.demos[0] - ref).max() > 5 * step
    np.testing.assert_array_equal(al.demos[1], ref)  # the reference maps onto itself
    assert al.distances[1] == 0.0


def test_fallback_is_used_when_dtaidistance_is_missing(monkeypatch):
    monkeypatch.setattr(align_module, "_dtaidistance", lambda: None)
    ref, demo, w = _known_warp(n=160)
    al = gmrgp.align_demos([demo, ref], reference=1)
    assert al.backend == "numpy"
    assert np.abs(al.paths[0][:, 1] - w[al.paths[0][:, 0]]).max() <= 2.0
    with pytest.raises(ValueError, match=r"gmrgp\[align\]"):
        gmrgp.dtw(demo, ref, backend="dtaidistance")


def test_medoid_reference_and_lengths():
    rng = np.random.default_rng(4)
    base = gmrgp.make_letter_b(5, 60, random_state=2)
    demos = [d[:: k + 1] + 0.3 * rng.standard_normal(2) for k, d in enumerate([base[0], base[1], base[2]])]
    demos += [base[3][:45], base[4]]
    al = gmrgp.align_demos(demos, backend="numpy")
    brute = np.array([[_brute_dtw(a, b) for b in demos] for a in demos])
    assert al.reference == int(np.argmin(brute.sum(axis=1)))
    np.testing.assert_allclose(al.distances, brute[:, al.reference], rtol=1e-10)
    n_ref = len(demos[al.reference])
    assert all(d.shape == (n_ref, 2) for d in al.demos)
    for demo, path in zip(demos, al.paths):
        _check_path(path, len(demo), n_ref)
    resampled = gmrgp.align_demos(demos, n_points=77, backend="numpy")
    assert all(d.shape == (77, 2) for d in resampled.demos)
    x, y = resampled.to_xy(dt=0.1)
    assert x.shape == (5 * 77, 1) and y.shape == (5 * 77, 2)
    # an external reference sequence
    ext = gmrgp.align_demos(demos, reference=base[0], backend="numpy")
    assert ext.reference is None and all(d.shape == base[0].shape for d in ext.demos)


def test_resample_method_and_demonstrations_input(tmp_path):
    demos = [np.linspace(0, 1, n)[:, None] * [1.0, -2.0] for n in (30, 50, 41)]
    al = gmrgp.align_demos(demos, "resample")
    assert al.paths is None and al.reference is None
    assert all(d.shape == (41, 2) for d in al.demos)  # the median length
    for d in al.demos:  # a straight line at constant speed resamples exactly
        np.testing.assert_allclose(d, np.linspace(0, 1, 41)[:, None] * [1.0, -2.0], atol=1e-12)
    np.savez(tmp_path / "d.npz", *demos)
    from_file = gmrgp.align_demos(gmrgp.read_demos(tmp_path / "d.npz"), "resample", n_points=20)
    assert all(d.shape == (20, 2) for d in from_file.demos)


def test_align_argument_errors():
    demos = [np.zeros((5, 2)), np.ones((6, 2))]
    with pytest.raises(ValueError, match="method"):
        gmrgp.align_demos(demos, "warp")
    with pytest.raises(TypeError, match="method"):
        gmrgp.align_demos(demos, 3)
    with pytest.raises(ValueError, match="output dimensions"):
        gmrgp.align_demos([np.zeros((5, 2)), np.zeros((5, 3))])
    with pytest.raises(ValueError, match="reference"):
        gmrgp.align_demos(demos, reference=2)
    with pytest.raises(ValueError, match="reference"):
        gmrgp.align_demos(demos, "resample", reference=0)
    with pytest.raises(TypeError, match="n_points"):
        gmrgp.align_demos(demos, n_points=3.5)
    with pytest.raises(ValueError, match="backend"):
        gmrgp.align_demos(demos, backend="fast")
    with pytest.raises(ValueError, match="demos is empty"):
        gmrgp.align_demos([])
    with pytest.raises(ValueError, match="non-finite"):
        gmrgp.align_demos([np.zeros((5, 2)), np.full((5, 2), np.nan)])
    with pytest.raises(ValueError, match="one 2-D array"):
        gmrgp.align_demos(np.zeros((5, 2)))


def test_times_of_read_demonstrations_carry_through(tmp_path):
    ref, demo, _ = _known_warp(n_ref=120, n=90)
    for name, d, dt in (("a", ref, 0.005), ("b", demo, 0.008)):
        t = dt * np.arange(len(d))
        np.savetxt(tmp_path / f"{name}.csv", np.column_stack([t, d]), delimiter=",", header="t,x,y", comments="")
    data = gmrgp.read_demos(tmp_path)
    al = gmrgp.align_demos(data, reference=0, backend="numpy")
    np.testing.assert_array_equal(al.times, data.times[0])  # the reference's own clock
    x, y = al.to_xy()
    np.testing.assert_array_equal(x[:, 0], np.tile(data.times[0], 2))
    assert y.shape == (240, 2)
    np.testing.assert_allclose(al.to_xy(dt=0.5)[0][:3, 0], [0.5, 1.0, 1.5])
    # resampling: the mean of the two clocks resampled to the common length
    res = gmrgp.align_demos(data, "resample", n_points=50)
    expected = np.mean([np.linspace(0, t[-1], 50) for t in data.times], axis=0)
    np.testing.assert_allclose(res.times, expected, rtol=1e-12, atol=1e-15)
    # an external reference sequence has no clock
    assert gmrgp.align_demos(data, reference=ref[::2], backend="numpy").times is None
