"""robots.peg.runs: one per-seed run for every experiment. Each experiment's run (robustness, task frames, online
re-planning, compliance) returns the same result type, built by the same steps; its plain-number views agree."""

import warnings
from types import SimpleNamespace

import numpy as np
import pytest

from robots.peg import compliance, frames, online, runs, task


class LineModel:
    """A stand-in learner, independent of any model library: the straight line from the demonstrations' mean first
    sample to their mean last one, with a constant covariance; conditioning and task frames leave it unchanged."""

    def __init__(self, demos, *_):
        self.a, self.b = np.mean([d[0] for d in demos], axis=0), np.mean([d[-1] for d in demos], axis=0)

    def predict_mean(self, x):
        s = np.clip(np.asarray(x, float)[:, :1] / task.DURATION, 0.0, 1.0)
        return self.a + s * (self.b - self.a)

    def predict(self, x):
        mean = self.predict_mean(x)
        return mean, np.tile(1e-4 * np.eye(3), (len(mean), 1, 1))

    def condition(self, x_via, y_via, via_variance):
        return self

    def at_frames(self, frames_):
        return self


def planner(posterior, times, x0):
    """A stand-in planner: the posterior's mean from x0's position, tracked with constant gains (K_p 100 1/s²)."""
    mean = posterior.predict_mean(times[:, None])
    mean = mean + (x0[:3] - mean[0]) * (1.0 - times / times[-1])[:, None]
    velocity = np.gradient(mean, times, axis=0)
    gains = np.tile(np.hstack([100.0 * np.eye(3), 20.0 * np.eye(3)]), (len(times) - 1, 1, 1))
    return SimpleNamespace(times=times, states=np.hstack([mean, velocity]), controls=np.zeros((len(times) - 1, 3)),
                           gains=gains)


class StubReplanner:
    """A stand-in re-planner: plans once (at its first update), then reports no update."""

    def __init__(self, model, times, *, via_variance, reachable):
        self.model, self.times, self.plan = model, times, None

    def prepare(self):
        return self

    def update(self, t, state, x_via=None, y_via=None, prior=None):
        first = self.plan is None
        if first:
            self.plan = planner(self.model, self.times, state)
        return SimpleNamespace(replanned=first, plan=self.plan, status=SimpleNamespace(value="replanned" if first
                                                                                       else "no update"),
                               latency=0.0, reasons=(), ignored_via_points=(), switch_jump=float("nan"))


LEARNERS = {runs.PRIOR: LineModel, "gp": LineModel, "mogp": LineModel}


def _the_runs(with_compliance: bool) -> dict[str, runs.SeedRun]:
    gmr = {"GMR": runs.METHODS["GMR"]}
    out = {"robustness": runs.run_seed(task.SeedSpec(seed=2), LEARNERS, planner, push=None, methods=["GMR"]),
           "task frames": frames.run_frame_seed(task.SeedSpec(seed=2), LEARNERS, {"frames": LineModel}, planner,
                                                methods=gmr),
           "online": online.run_online_seed(2, LEARNERS, StubReplanner, frame_learners={"frames": LineModel})}
    if with_compliance:
        out["compliance"] = compliance.compliance_seed(2, LEARNERS, {1.0: planner}, [0.0], [0.5])
    return out


def _check_common(results: dict[str, runs.SeedRun]) -> None:
    for name, run in results.items():
        assert type(run) is runs.SeedRun, name
        draw = frames.draw_frame_seed if name == "task frames" else task.draw_seed
        timing = task.DEFAULT_TIMING if name == "robustness" else "legacy"  # frames, online, compliance: legacy
        np.testing.assert_array_equal(run.start, draw(task.SeedSpec(seed=2, timing=timing)).start)  # its own draw
        assert run.seed == 2 and np.isfinite(run.wall_s) and run.cpu_s >= 0.0, name
        assert run.draw is None and run.models is None and all(e.log is None for e in run.evaluations.values()), name
        assert isinstance(run.fit_warnings, tuple), name


def test_every_experiment_returns_the_one_seed_run():
    """Robustness, task frames and online runs: one type, one draw, the same methods' numbers where they meet."""
    results = _the_runs(with_compliance=False)
    _check_common(results)
    robust, framed, moving = results["robustness"], results["task frames"], results["online"]
    assert set(robust.evaluations) == {"GMR"}
    assert set(framed.evaluations) == {"GMR"} | set(frames.FRAME_METHODS)
    assert set(framed.frame_via) == set(frames.FRAME_METHODS) and "end" not in framed.frame_via[
        "GMR-based GP (task frames)"].labels
    assert set(moving.evaluations) == set(online.METHODS) and set(moving.details["cycles"]) == set(online.METHODS[1:])
    # the plain-number views of one type: every run's to_dict has the same keys
    assert len({tuple(sorted(set(r.to_dict()) - {"frame_via_points"})) for r in results.values()}) == 1
    # the online run's per-method view is the evaluation and the cycles it holds
    for name, method_run in moving.method_runs().items():
        assert method_run.evaluation is moving.evaluations[name]
        assert method_run.cycles == moving.details["cycles"].get(name, [])
    # the former dict results' keys still read, with a warning
    with pytest.warns(DeprecationWarning, match="SeedRun"):
        assert moving["initial_via"] is moving.details["initial_via"]
    with pytest.warns(DeprecationWarning, match="SeedRun"):
        assert moving["runs"]["MOGP"].evaluation is moving.evaluations["MOGP"]
    with pytest.warns(DeprecationWarning, match="SeedRun"):
        assert frames.FrameSeedRun is runs.SeedRun


@pytest.mark.slow
def test_the_compliance_run_is_the_one_seed_run_too():
    pytest.importorskip("mujoco")
    results = _the_runs(with_compliance=True)
    _check_common(results)
    run = results["compliance"]
    assert run.via is None and run.evaluations == {}
    methods = {r["method"] for r in run.details["records"]}
    assert methods == {compliance.REFERENCE_METHOD, "MOGP", *compliance.CONSTANT_METHODS}
    np.testing.assert_allclose(np.linalg.norm(run.details["direction"]), 1.0, rtol=1e-12)
    with pytest.warns(DeprecationWarning, match="SeedRun"):
        assert run["records"] is run.details["records"]


def test_fitting_warnings_are_recorded_once_never_shown():
    def warns(demos, dt, *extra):
        warnings.warn("on its bound", RuntimeWarning, stacklevel=2)
        warnings.warn("on its bound", RuntimeWarning, stacklevel=2)
        return LineModel(demos)

    demos = task.make_demos(2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # shown would raise here
        models, caught = runs.fit_models(demos, {"a": warns, "b": warns}, "frames")
    assert set(models) == {"a", "b"} and caught == ("RuntimeWarning: on its bound",)
