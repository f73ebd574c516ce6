"""gmrgp.io: model files (save / load, atomic writes), validated on reading; what the fit reported is kept."""

import json
import os
import re
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import gmrgp


@pytest.fixture(scope="module")
def models(b_model):
    x, y, gmm, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=np.linspace(0.1, 0.5, 6), kernels="matern32", noise_variance=[1e-3, 2e-3])
    post = gp.condition([[0.2], [1.4]], [[-5.0, -3.0], [2.0, 1.0]], [0.0, 1e-2])
    composite = gmrgp.GMRGP(gmr, kernels=gmrgp.Matern52(0.3) * gmrgp.RBF(2.0))
    return gmm, gmr, gp, post, composite


def test_save_load_round_trip(tmp_path, models):
    t = np.linspace(-0.5, 2.5, 41)[:, None]
    gmm, gmr, gp, post, composite = models
    for i, model in enumerate(models):
        path = tmp_path / f"m{i}.npz"
        gmrgp.save(model, path)
        loaded = gmrgp.load(path)
        assert type(loaded) is type(model)
        if isinstance(model, gmrgp.GaussianMixture):
            np.testing.assert_array_equal(loaded.score_samples(np.c_[t, t, t]), model.score_samples(np.c_[t, t, t]))
        else:
            for a, b in zip(loaded.predict(t), model.predict(t)):
                np.testing.assert_array_equal(a, b)
    with np.load(tmp_path / "m3.npz", allow_pickle=False) as f:
        assert {"meta", "weights", "means", "covariances", "in_dims", "x_via", "noise_via"} <= set(f.files)


def test_corrupt_or_foreign_files_raise(tmp_path, models):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(gmrgp.ModelFileError, match="not a readable gmrgp model file"):
        gmrgp.load(bad)
    np.savez(tmp_path / "foreign.npz", a=np.zeros(3))
    with pytest.raises(gmrgp.ModelFileError, match="corrupt or incomplete"):
        gmrgp.load(tmp_path / "foreign.npz")
    gmrgp.save(models[2], tmp_path / "gp.npz")
    with np.load(tmp_path / "gp.npz") as f:
        parts = {k: f[k] for k in f.files}
    parts["covariances"] = -parts["covariances"]
    np.savez(tmp_path / "neg.npz", **parts)
    with pytest.raises(gmrgp.ModelFileError, match="positive definite"):
        gmrgp.load(tmp_path / "neg.npz")
    parts["meta"] = np.array('{"format": "gmrgp", "version": 99}')
    np.savez(tmp_path / "v99.npz", **parts)
    with pytest.raises(gmrgp.ModelFileError, match="version 99"):
        gmrgp.load(tmp_path / "v99.npz")
    obj = tmp_path / "pickled.npz"
    np.savez(obj, meta=np.array([{"format": "gmrgp"}], dtype=object))
    with pytest.raises(gmrgp.ModelFileError):
        gmrgp.load(obj)


# ---------------------------------------------------------------------------------------------- demos: never NaN


# ---------------------------------------------------------------------------------------------- save: atomic
def _child(script, cwd):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(gmrgp.__file__).parents[1]),
                                                        os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-c", textwrap.dedent(script)], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=env)


FULL_DISK = """
    import resource, signal, sys
    import numpy as np, gmrgp
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead of killing us
    rng = np.random.default_rng(0)
    a = rng.standard_normal((30, 5, 5))
    big = gmrgp.GaussianMixture.from_params(np.full(30, 1 / 30), rng.standard_normal((30, 5)),
                                            a @ a.transpose(0, 2, 1) + np.eye(5))
    if {first}:
        gmrgp.save(gmrgp.GaussianMixture.from_params([1.0], [[0.0]], [[[2.0]]]), "model.npz")
    resource.setrlimit(resource.RLIMIT_FSIZE, (3000, 3000))
    try:
        gmrgp.save(big, "model.npz")
    except OSError as exc:
        sys.exit(0)
    sys.exit(3)
"""


@pytest.mark.slow  # a child process
@pytest.mark.skipif(sys.platform == "win32", reason="RLIMIT_FSIZE is POSIX")
@pytest.mark.parametrize("first", [True, False], ids=["over-a-previous-file", "first-save"])
def test_a_save_that_fills_the_disk_keeps_the_previous_file(tmp_path, first):
    """A write that really fails (the file-size limit of a child process): the save raises OSError, the previous
    file stays loadable, and no temporary or partial file is left behind."""
    out = _child(FULL_DISK.format(first=first), tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr  # the big save failed with an OSError
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == (["model.npz"] if first else []), names  # no temporary file, no partial file
    if first:
        back = gmrgp.load(tmp_path / "model.npz")
        assert back.n_components == 1 and back.covariances_[0, 0, 0] == 2.0


def test_a_save_that_fails_at_fsync_keeps_the_previous_file(tmp_path, monkeypatch, models):
    path = tmp_path / "m.npz"
    gmrgp.save(models[0], path)
    before = path.read_bytes()

    def fail(fd):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OSError, match="Input/output"):
        gmrgp.save(models[3], path)
    monkeypatch.undo()
    assert path.read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["m.npz"]


def test_save_writes_a_file_like_open_does(tmp_path, models):
    """Permissions follow the umask as for any new file; nothing but the file is left in the folder."""
    gmrgp.save(models[1], tmp_path / "m.npz")
    (tmp_path / "reference").write_bytes(b"")
    assert (tmp_path / "m.npz").stat().st_mode == (tmp_path / "reference").stat().st_mode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz", "reference"]


def test_a_model_that_cannot_be_read_back_is_not_saved(tmp_path, models):
    class Bare(gmrgp.Matern52):  # a user kernel without a file spec
        def spec(self):
            raise NotImplementedError("Bare has no spec")

    gmm, gmr, *_ = models
    model = gmrgp.GMRGP(gmr, kernels=[Bare(0.3) for _ in range(gmr.n_components)])
    with pytest.raises(gmrgp.ModelFileError, match="spec"):
        gmrgp.save(model, tmp_path / "m.npz")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(TypeError, match="model"):
        gmrgp.save("not a model", tmp_path / "m.npz")
    with pytest.raises(TypeError, match="path"):
        gmrgp.save(gmm, 3)


# ---------------------------------------------------------------------------------------------- load: every field
def _parts(path):
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def _meta(**changes):
    def edit(parts):
        parts["meta"] = np.array(json.dumps({**json.loads(str(parts["meta"])), **changes}))

    return edit


def _put(key, value):
    def edit(parts):
        parts[key] = value

    return edit


EDITS = {
    "meta-list": (_put("meta", np.array("[1, 2]")), "JSON object"),
    "meta-number": (_put("meta", np.array("3")), "JSON object"),
    "meta-bytes": (_put("meta", np.frombuffer(b"{}", dtype=np.uint8)), "meta"),
    "kernel-spec-list": (_meta(kernels=[[1, 2]] * 6), "kernel spec must be a JSON object"),
    "kernel-spec-string": (_meta(kernels=["matern52"] * 6), "kernel spec must be a JSON object"),
    "kernel-type-unknown": (_meta(kernels=[{"type": "cosine", "lengthscale": 1.0}] * 6), "cosine"),
    "kernel-lengthscale-nan": (_meta(kernels=[{"type": "rbf", "lengthscale": float("nan")}] * 6), "lengthscale"),
    "kernel-sum-one-part": (_meta(kernels=[{"type": "sum", "kernels": [{"type": "rbf", "lengthscale": 1.0}]}] * 6),
                            "2 kernels"),
    "kernels-too-few": (_meta(kernels=[{"type": "rbf", "lengthscale": 1.0}]), "kernels"),
    "reg-negative": (_meta(reg=-1e-3), "reg"),
    "reg-nan": (_meta(reg=float("nan")), "reg"),
    "reg-bool": (_meta(reg=True), "reg"),
    "version-future": (_meta(version=2), "newer gmrgp"),
    "version-float": (_meta(version=1.0), "version"),
    "kind-unknown": (_meta(kind="Pipeline"), "kind"),
    "kind-mismatch": (_meta(kind="GaussianMixture"), "unexpected"),
    "format-other": (_meta(format="sklearn"), "format"),
    "in_dims-fractional": (_put("in_dims", np.array([0.5])), "in_dims"),
    "in_dims-2d": (_put("in_dims", np.array([[0]])), "in_dims"),
    "in_dims-out-of-range": (_put("in_dims", np.array([3])), "in_dims"),
    "weights-int": (_put("weights", np.array([1, 0, 0, 0, 0, 0])), "weights"),
    "means-nan": (lambda p: p["means"].__setitem__((0, 0), np.nan), "means"),
    "covariances-singular": (lambda p: p["covariances"].__setitem__(2, np.ones((3, 3))), "positive definite"),
    "noise_variance-zero": (_put("noise_variance", np.array([0.0, 1e-3])), "noise_variance"),
    "noise_via-missing": (lambda p: p.pop("noise_via"), "noise_via"),
    "x_via-strings": (_put("x_via", np.array([["a"], ["b"]])), "x_via"),
    "x_via-nan": (lambda p: p["x_via"].__setitem__((0, 0), np.nan), "x_via"),
    "extra-array": (_put("script", np.zeros(2)), "script"),
}


@pytest.mark.parametrize("edit, words", list(EDITS.values()), ids=list(EDITS))
def test_load_validates_every_field(tmp_path, models, edit, words):
    path = tmp_path / "post.npz"
    gmrgp.save(models[3], path)
    parts = _parts(path)
    edit(parts)
    np.savez(tmp_path / "bad.npz", **parts)
    with pytest.raises(gmrgp.ModelFileError, match=re.escape(words)):
        gmrgp.load(tmp_path / "bad.npz")


def test_load_rejects_files_that_are_not_model_archives(tmp_path, models):
    np.save(tmp_path / "w.npy", np.zeros(3))
    with pytest.raises(gmrgp.ModelFileError, match=r"w\.npy.*single \.npy array"):
        gmrgp.load(tmp_path / "w.npy")
    gmrgp.save(models[3], tmp_path / "post.npz")
    data = (tmp_path / "post.npz").read_bytes()
    for cut in (30, len(data) // 2, len(data) - 1):
        (tmp_path / "cut.npz").write_bytes(data[:cut])
        with pytest.raises(gmrgp.ModelFileError, match="cut.npz"):
            gmrgp.load(tmp_path / "cut.npz")
    parts = _parts(tmp_path / "post.npz")
    parts["weights"] = parts["weights"].astype(object)
    np.savez(tmp_path / "obj.npz", **parts)
    with pytest.raises(gmrgp.ModelFileError, match="pickled"):
        gmrgp.load(tmp_path / "obj.npz")
    with pytest.raises(FileNotFoundError):
        gmrgp.load(tmp_path / "missing.npz")
    with pytest.raises(TypeError, match="path"):
        gmrgp.load(None)


def test_a_fitted_mixture_with_an_empty_component_saves_and_loads(tmp_path):
    rng = np.random.default_rng(0)
    x = np.vstack([rng.standard_normal((200, 2)), np.full((3, 2), 50.0)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        gmm = gmrgp.GaussianMixture(4, init="kmeans", random_state=0).fit(x)
    gmrgp.save(gmm, tmp_path / "g.npz")
    np.testing.assert_array_equal(gmrgp.load(tmp_path / "g.npz").score_samples(x), gmm.score_samples(x))


@pytest.mark.parametrize("where", ["missing-folder", "proc"])
def test_a_failed_save_names_the_callers_path_not_the_temporary_file(tmp_path, where):
    gmm = gmrgp.GaussianMixture.from_params([1.0], [[0.0, 0.0]], [np.eye(2)])
    if where == "proc":
        if not os.path.isdir("/proc/self"):
            pytest.skip("needs /proc, a folder that refuses new files")
        path = "/proc/x.npz"
    else:
        path = str(tmp_path / "no-such-folder" / "x.npz")
    with pytest.raises(OSError) as info:
        gmrgp.save(gmm, path)
    assert info.value.filename == path and path in str(info.value), str(info.value)
    assert ".tmp" not in str(info.value)
    with pytest.raises(type(info.value), match="x.npz"):  # the same for any writer of the layer
        with gmrgp.io.atomic_write(path, "w") as f:
            f.write("never")


def test_atomic_write_keeps_the_previous_file_when_the_block_fails(tmp_path):
    from gmrgp.io import atomic_write

    target = tmp_path / "out.txt"
    with atomic_write(target, "w") as f:
        f.write("first")
    with pytest.raises(RuntimeError, match="mid-write"):
        with atomic_write(target, "w") as f:
            f.write("second, half")
            raise RuntimeError("mid-write")
    assert target.read_text() == "first"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]  # no temporary file left behind
    with pytest.raises(ValueError, match="mode"):
        with atomic_write(target, "a"):
            pass


def test_a_model_file_with_a_malformed_fit_result_is_refused(tmp_path):
    import io as _io

    demos = gmrgp.make_letter_b(3, 40, random_state=0)
    x, y = gmrgp.stack_demos(demos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = gmrgp.GMRGP(gmrgp.GMR(gmrgp.GaussianMixture(3).fit(np.hstack([x, y]), n_demos=3), 1)).fit(
            x, y, max_iter=5)
    gmrgp.save(gp, tmp_path / "m.npz")
    back = gmrgp.load(tmp_path / "m.npz")
    assert back.fit_result_.nit == gp.fit_result_.nit and back.fit_result_.message == str(gp.fit_result_.message)
    with np.load(tmp_path / "m.npz") as f:
        data = {k: f[k] for k in f.files}
    meta = json.loads(str(data["meta"]))
    for broken in ({**meta["fit_result"], "at_bounds": [{"name": "x", "side": "middle", "bound": 1.0}]},
                   {**meta["fit_result"], "fun": "low"}, "not an object"):
        buf = _io.BytesIO()
        np.savez(buf, **{**data, "meta": np.array(json.dumps({**meta, "fit_result": broken}))})
        (tmp_path / "bad.npz").write_bytes(buf.getvalue())
        with pytest.raises(gmrgp.ModelFileError, match="fit_result"):
            gmrgp.load(tmp_path / "bad.npz")

