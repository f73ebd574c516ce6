"""control.RecedingPlanner: re-planning from the measured state, equal to a fresh plan, no compilation in the loop,
continuity at a switch, and the faults of perception (drop-outs, invalid or unreachable via-points, the past)."""

import re

import numpy as np
import pytest

import control
from control import _riccati

HAS_COMPILER = _riccati._compiler() is not None
DT = 0.01
TIMES = DT * np.arange(301)  # the peg-in-hole grid: 3 s at 10 ms
SETTINGS = dict(R=0.1, scale=1.0, min_variance=1e-6, max_precision=1e6, terminal_weight="hold")



class TinyGP:
    """A small exact GP per axis (RBF, shared over the 3 axes) with a smooth prior mean: a stand-in model."""

    calls = {"condition": 0, "predict": 0}

    def __init__(self, lengthscale=0.3, variance=0.01, x_via=None, y_via=None, noise=None):
        self.lengthscale, self.variance = lengthscale, variance
        self.x_via, self.y_via, self.noise = x_via, y_via, noise

    def prior_mean(self, t):
        return np.stack([0.3 * np.sin(t), 0.2 * np.cos(2 * t), 0.1 * t + 0.2], axis=1)

    def k(self, a, b):
        return self.variance * np.exp(-0.5 * (a[:, None] - b[None, :]) ** 2 / self.lengthscale**2)

    def condition(self, x_via, y_via, noise_variance=None):
        TinyGP.calls["condition"] += 1
        x, y = np.asarray(x_via, float).reshape(-1), np.asarray(y_via, float)
        noise = np.full(x.size, 1e-8 if noise_variance is None else float(noise_variance))
        if self.x_via is not None:  # conditioning a posterior adds via-points (as gmrgp.GMRGP)
            x, y = np.concatenate([self.x_via, x]), np.vstack([self.y_via, y])
            noise = np.concatenate([self.noise, noise])
        if np.unique(x).size < x.size:
            raise ValueError("x_via has duplicated times")
        return TinyGP(self.lengthscale, self.variance, x, y, noise)

    def predict(self, x):
        TinyGP.calls["predict"] += 1
        t = np.asarray(x, float)[:, 0]
        mean = self.prior_mean(t)
        var = np.full(t.size, self.variance)
        if self.x_via is not None:
            K = self.k(self.x_via, self.x_via) + np.diag(self.noise)
            ks = self.k(t, self.x_via)
            L = np.linalg.cholesky(K)
            A = np.linalg.solve(L, ks.T)
            mean = mean + ks @ np.linalg.solve(K, self.y_via - self.prior_mean(self.x_via))
            var = var - (A * A).sum(axis=0)
        return mean, var[:, None, None] * np.eye(3)


def scene(model, shift=None):
    """Five via-points (start, two over an obstacle, above the hole, the end) off the prior mean."""
    x_via = np.array([[0.0], [0.8], [1.4], [2.0], [3.0]])
    offsets = np.array([[0, 0, 0], [0.05, 0.02, 0.1], [0.05, 0.0, 0.1], [0.0, -0.03, 0.0], [0.02, 0.02, -0.05]])
    y_via = model.prior_mean(x_via[:, 0]) + offsets
    if shift is not None:
        index, delta = shift
        y_via[index] += delta
    return x_via, y_via


def planner(model, **kwargs):
    return control.RecedingPlanner(model, TIMES, via_variance=1e-8, jit=kwargs.pop("jit", False),
                                   **SETTINGS, **kwargs)


def fresh_plan(model, x_via, y_via, t, state):
    """The plan of the remaining horizon made from scratch, with the one-shot API."""
    steps = int(round((TIMES[-1] - t) / DT))
    return control.plan_from_posterior(model.condition(x_via, y_via, 1e-8), t + DT * np.arange(steps + 1), state,
                                       jit=False, **SETTINGS)


def assert_same_plan(a, b, rtol=1e-9):
    for name in ("times", "states", "controls", "gains", "feedforward"):
        expected = getattr(b, name)  # tiny entries (cross-axis gains) compared to the scale of the largest
        np.testing.assert_allclose(getattr(a, name), expected, rtol=rtol,
                                   atol=1e-10 * max(1.0, float(np.abs(expected).max())), err_msg=name)


@pytest.fixture
def model():
    return TinyGP()


# ------------------------------------------------------------------ the plan of a cycle


def test_each_cycle_equals_a_fresh_plan_of_the_remaining_horizon(model):
    x_via, y_via = scene(model)
    p = planner(model).prepare()
    x0 = np.r_[y_via[0], 0.0, 0.0, 0.0]
    first = p.update(0.0, x0, x_via, y_via)
    assert first.status == "replanned" and first.replanned and np.isnan(first.switch_jump)
    assert_same_plan(first.plan, fresh_plan(model, x_via, y_via, 0.0, x0))
    state = first.plan.states[57] + np.array([0.004, -0.002, 0.001, 0.01, 0.0, -0.02])  # off the plan
    later = p.update(0.57, state, *scene(model, (2, [0.0, 0.01, 0.0])))  # padded: 243 of 300 steps
    assert later.plan.horizon == 243 and later.plan.times[0] == pytest.approx(0.57)
    np.testing.assert_array_equal(later.plan.states[0], state)  # starts from the measured state
    assert_same_plan(later.plan, fresh_plan(model, *scene(model, (2, [0.0, 0.01, 0.0])), 0.57, state))
    assert p.plan_ is later.plan and p.n_cycles_ == 2


def test_no_build_or_compilation_after_prepare(model):
    """Every remaining length is padded to a compiled one: the function cache is never missed in the loop."""
    p = planner(model, horizons=(75, 150, 300)).prepare()
    assert [info.horizon for info in p.riccati_functions_] == [75, 150, 300]
    builds = _riccati.get_riccati_function.cache_info().misses
    built = control.riccati_functions_built()
    rng = np.random.default_rng(0)
    x_via, y_via = scene(model)
    state = np.r_[y_via[0], 0.0, 0.0, 0.0]
    lengths = set()
    for t in np.arange(0.0, 2.99, 0.06):
        result = p.update(t, state, x_via, y_via + rng.normal(0, 0.002, y_via.shape))
        lengths.add(result.plan.horizon)
        state = result.plan.states[3]
    assert _riccati.get_riccati_function.cache_info().misses == builds
    assert control.riccati_functions_built() == built  # the public counter agrees
    assert len(lengths) > 40  # many lengths served by three compiled functions


class MovedGP(TinyGP):
    """TinyGP with its prior mean moved by ``offset``: another prior (e.g. a task-parameterized one at new frames)."""

    def __init__(self, offset, **kwargs):
        super().__init__(**kwargs)
        self.offset = np.asarray(offset, float)

    def prior_mean(self, t):
        return super().prior_mean(t) + self.offset

    def condition(self, x_via, y_via, noise_variance=None):
        post = super().condition(x_via, y_via, noise_variance)
        return MovedGP(self.offset, lengthscale=self.lengthscale, variance=self.variance, x_via=post.x_via,
                       y_via=post.y_via, noise=post.noise)


def test_a_prior_swap_equals_planning_from_scratch_with_the_new_prior(model):
    """update(..., prior=new) plans as a fresh planner (and the one-shot API) would with the new prior, builds and
    compiles nothing, and replaces the model only when the cycle re-plans."""
    x_via, y_via = scene(model)
    p = planner(model, horizons=(150, 300), reachable=lambda y: np.linalg.norm(y, axis=1) < 1.0).prepare()
    x0 = np.r_[y_via[0], 0.0, 0.0, 0.0]
    early = p.update(0.0, x0, prior=MovedGP([0.01, 0.0, 0.0]))  # nothing to condition it on yet
    assert early.status == "rejected" and p.model is model and "without via-points" in early.reasons[0]
    first = p.update(0.0, x0, x_via, y_via)
    builds, built = _riccati.get_riccati_function.cache_info().misses, control.riccati_functions_built()
    new = MovedGP([0.03, -0.02, 0.01], lengthscale=0.25, variance=0.02)
    state = first.plan.states[57] + np.array([0.004, -0.002, 0.001, 0.01, 0.0, -0.02])
    moved = scene(model, (3, [0.0, 0.01, 0.0]))
    swapped = p.update(0.57, state, *moved, prior=new)
    assert swapped.replanned and p.model is new and not swapped.incremental
    again = MovedGP([-0.01, 0.02, 0.0])  # a new prior alone: the accepted via-points are conditioned on it
    state2 = swapped.plan.states[20]
    alone = p.update(0.77, state2, prior=again)
    assert alone.replanned and p.model is again
    far = MovedGP([2.0, 0.0, 0.0])  # its mean leaves the reachable set: rejected, the model and the plan kept
    bad = p.update(0.8, state2, *moved, prior=far)
    assert bad.status == "rejected" and p.model is again and p.plan_ is alone.plan
    assert "the new prior's mean" in bad.reasons[-1] and "unreachable" in bad.reasons[-1]
    assert _riccati.get_riccati_function.cache_info().misses == builds  # nothing built in the loop
    assert control.riccati_functions_built() == built
    # the references (they compile their own shapes, so after the count)
    assert_same_plan(swapped.plan, fresh_plan(new, *moved, 0.57, state))
    assert_same_plan(swapped.plan, planner(new).prepare().update(0.57, state, *moved).plan)
    assert_same_plan(alone.plan, fresh_plan(again, *moved, 0.77, state2))
    with pytest.raises(TypeError, match="prior"):
        p.update(0.9, state2, *moved, prior=object())


@pytest.mark.slow  # compiles the LQR with the C compiler (a subprocess, ~2 s per shape)
@pytest.mark.skipif(not HAS_COMPILER, reason="no C compiler: JIT not available")
def test_no_jit_compilation_inside_the_loop(model, monkeypatch):
    p = control.RecedingPlanner(model, DT * np.arange(101), via_variance=1e-8, jit=True, **SETTINGS).prepare()
    assert p.riccati_functions_[0].jit
    compiled = []
    original = _riccati._make_function
    monkeypatch.setattr(_riccati, "_make_function", lambda *a, **k: compiled.append(a[0]) or original(*a, **k))
    x_via, y_via = scene(model)
    x_via = x_via * (1.0 / 3.0)  # the same scene on a 1 s task
    for t in np.arange(0.0, 0.95, 0.02):
        assert p.update(t, np.r_[y_via[0], 0, 0, 0], x_via, y_via).replanned
    assert compiled == []


# ------------------------------------------------------------------ continuity at a switch


@pytest.mark.parametrize("t_switch, index", [(0.5, 1), (0.7, 1), (1.2, 2), (1.9, 3)])
def test_commanded_control_at_a_switch(model, t_switch, index):
    """Unchanged scene: no jump (the rest of an optimal plan is optimal). Moved via-point: the jump is linear in
    the move and within the documented switch bound."""
    x_via, y_via = scene(model)
    x0 = np.r_[y_via[0], 0.0, 0.0, 0.0]
    k = int(round(t_switch / DT))
    jumps = {}
    for delta in (0.0, 1e-3, 2e-3):
        p = planner(model)
        old = p.update(0.0, x0, x_via, y_via).plan
        result = p.update(t_switch, old.states[k], *scene(model, (index, [delta, -delta, 0.5 * delta])))
        u_old = old.control_at(k, old.states[k])
        assert result.switch_jump == pytest.approx(np.linalg.norm(result.plan.controls[0] - u_old), abs=1e-12)
        jumps[delta] = result.switch_jump
        if delta == 0.0:
            assert result.switch_jump < 1e-9 * np.linalg.norm(u_old)
            np.testing.assert_allclose(result.plan.controls, old.controls[k:], rtol=1e-8, atol=1e-9)
            continue
        times = result.plan.times[:, None]
        change = model.condition(*scene(model, (index, [delta, -delta, 0.5 * delta])), 1e-8).predict(times)[0] \
            - model.condition(x_via, y_via, 1e-8).predict(times)[0]
        velocity = np.gradient(change, DT, axis=0)
        acceleration = np.gradient(velocity, DT, axis=0)
        K = result.plan.gains[0]
        bound = (np.linalg.norm(K[:, :3], 2) * np.linalg.norm(change, axis=1).max()
                 + np.linalg.norm(K[:, 3:], 2) * np.linalg.norm(velocity, axis=1).max()
                 + np.linalg.norm(acceleration, axis=1).max())
        assert 0 < result.switch_jump <= bound
    assert jumps[2e-3] == pytest.approx(2 * jumps[1e-3], rel=1e-6)  # linear in the move


# ------------------------------------------------------------------ faults


def test_perception_drop_out_keeps_the_last_plan(model):
    p = planner(model)
    x_via, y_via = scene(model)
    plan = p.update(0.0, np.r_[y_via[0], 0, 0, 0], x_via, y_via).plan
    for t in (0.1, 0.2, 0.3, 0.4):  # 0.3 s and more without an update
        result = p.update(t, plan.states[int(round(t / DT))])
        assert result.status == control.PlanStatus.NO_UPDATE and result.plan is plan
        assert "no perception update" in result.reasons[0] and f"{t:.3g} s ago" in result.reasons[0]


@pytest.mark.parametrize(
    "change, reason",
    [
        (lambda x, y: (x, np.where(np.arange(5)[:, None] == 2, np.nan, y)), r"^y_via\[2\] contains non-finite"),
        (lambda x, y: (x, y[:, :2]), "^y_via has shape"),
        (lambda x, y: (x[:0], y[:0]), "^x_via has shape"),
        (lambda x, y: (x, None), "^y_via is None"),
        (lambda x, y: (x, "far"), "^y_via must be array-like of real numbers"),
        (lambda x, y: (np.vstack([x[:4], [[2.0]]]), y), "^conditioning on the via-points failed: x_via has dup"),
    ],
)
def test_invalid_via_points_keep_the_last_feasible_plan(model, change, reason):
    p = planner(model)
    x_via, y_via = scene(model)
    plan = p.update(0.0, np.r_[y_via[0], 0, 0, 0], x_via, y_via).plan
    result = p.update(0.5, plan.states[50], *change(x_via, y_via))
    assert result.status == "rejected" and result.plan is plan and p.plan_ is plan
    assert result.reasons[-1].endswith("last feasible plan kept")
    assert any(re.match(reason, r) for r in result.reasons), result.reasons


def test_unreachable_via_point_keeps_the_last_feasible_plan(model):
    def reachable(y):  # a workspace: everything below 0.5 m
        return y[:, 2] < 0.5

    p = planner(model, reachable=reachable)
    x_via, y_via = scene(model)
    plan = p.update(0.0, np.r_[y_via[0], 0, 0, 0], x_via, y_via).plan
    result = p.update(0.5, plan.states[50], *scene(model, (2, [0.0, 0.0, 0.4])))
    assert result.status == "rejected" and result.plan is plan
    assert "via-point 2 at" in result.reasons[0] and "unreachable" in result.reasons[0]
    assert p.update(0.52, plan.states[52], x_via, y_via).replanned  # reachable again


def test_changes_in_the_past_are_ignored_and_reported(model):
    p = planner(model)
    x_via, y_via = scene(model)
    p.update(0.0, np.r_[y_via[0], 0, 0, 0], x_via, y_via)
    state = p.plan_.states[90]
    moved = scene(model, (1, [0.03, 0.0, 0.0]))  # via-point 1 (t = 0.8 s) is behind us at t = 0.9 s
    result = p.update(0.9, state, *moved)
    assert result.replanned and result.ignored_via_points == (1,)
    assert "via-point 1 (t = 0.8 s) is in the past" in result.reasons[0]
    assert_same_plan(result.plan, fresh_plan(model, x_via, y_via, 0.9, state))  # the accepted one was kept
    np.testing.assert_array_equal(p.y_via_, y_via)
    # a via-point moved from the future into the past: ignored too
    x_late = x_via.copy()
    x_late[2] = 0.85
    result = p.update(0.9, state, x_late, y_via)
    assert result.ignored_via_points == (2,) and "before the current time" in result.reasons[0]
    # a new via-point in the past: dropped
    result = p.update(0.9, state, np.vstack([x_via, [[0.5]]]), np.vstack([y_via, y_via[1]]))
    assert result.replanned and result.ignored_via_points == (5,) and "dropped" in result.reasons[0]
    assert p.x_via_.shape == (5, 1)


def test_min_lead_treats_via_points_just_ahead_as_past(model):
    p = planner(model, min_lead=0.1)
    x_via, y_via = scene(model)
    p.update(0.0, np.r_[y_via[0], 0, 0, 0], x_via, y_via)
    result = p.update(0.75, p.plan_.states[75], *scene(model, (1, [0.03, 0.0, 0.0])))  # 0.8 s is 0.05 s ahead
    assert result.replanned and result.ignored_via_points == (1,) and "within min_lead" in result.reasons[0]
    np.testing.assert_array_equal(p.y_via_, y_via)
    result = p.update(0.6, p.plan_.states[0], *scene(model, (1, [0.03, 0.0, 0.0])))  # 0.2 s ahead: used
    assert result.ignored_via_points == () and p.y_via_[1, 0] == pytest.approx(y_via[1, 0] + 0.03)


def test_end_of_the_horizon_keeps_the_plan(model):
    p = planner(model)
    x_via, y_via = scene(model)
    plan = p.update(0.0, np.r_[y_via[0], 0, 0, 0], x_via, y_via).plan
    result = p.update(2.996, plan.states[-1], x_via, y_via)
    assert result.status == "finished" and result.plan is plan


def test_unchanged_via_points_reuse_the_posterior(model):
    p = planner(model)
    x_via, y_via = scene(model)
    p.update(0.0, np.r_[y_via[0], 0, 0, 0], x_via, y_via)
    before = dict(TinyGP.calls)
    state = p.plan_.states[10] + 1e-3
    result = p.update(0.1, state, x_via.copy(), y_via.copy())
    # neither conditioned nor predicted again: the end of the last plan's reference and covariances serve
    assert TinyGP.calls["condition"] == before["condition"] and TinyGP.calls["predict"] == before["predict"]
    assert result.timings.solve_s > 0 and result.latency >= result.timings.solve_s
    assert_same_plan(result.plan, fresh_plan(model, x_via, y_via, 0.1, state))
    calls = TinyGP.calls["predict"]
    off_grid = p.update(0.1 + DT / 3, state, x_via.copy(), y_via.copy())  # another grid: predicted
    assert TinyGP.calls["predict"] == calls + 1
    assert_same_plan(off_grid.plan, fresh_plan(model, x_via, y_via, 0.1 + DT / 3, state))
    no_reuse = planner(model, reuse=False)
    no_reuse.update(0.0, np.r_[y_via[0], 0, 0, 0], x_via, y_via)
    calls = TinyGP.calls["predict"]
    no_reuse.update(0.1, state, x_via.copy(), y_via.copy())
    assert TinyGP.calls["predict"] == calls + 1


# ------------------------------------------------------------------ with gmrgp's GMR-based GP


@pytest.fixture(scope="module")
def letter_model():
    import gmrgp

    demos = gmrgp.make_letter_b(5, 200, random_state=1)
    x, y = gmrgp.stack_demos(demos)
    gmm = gmrgp.GaussianMixture(6).fit(np.hstack([x, y]), n_demos=5)
    return gmrgp.GMRGP(gmrgp.GMR(gmm, 1))


@pytest.mark.parametrize("max_incremental", [0, 2])
def test_gmrgp_posterior_cycle_equals_a_fresh_plan(letter_model, max_incremental):
    times = np.linspace(0.0, 1.0, 101)
    x_via = np.array([[0.0], [0.4], [0.7], [1.0]])
    mean, _ = letter_model.predict(x_via)
    y_via = mean + np.array([[0, 0], [0.5, -0.3], [0.2, 0.4], [0, 0]])
    p = control.RecedingPlanner(letter_model, times, via_variance=1e-6, R=0.1, jit=False,
                                max_incremental=max_incremental).prepare()
    p.update(0.0, np.r_[y_via[0], 0, 0], x_via, y_via)
    moved = y_via.copy()
    moved[2] += [0.1, -0.05]
    state = p.plan_.states[30]
    result = p.update(0.3, state, x_via, moved)
    assert result.replanned
    reference = control.plan_from_posterior(letter_model.condition(x_via, moved, 1e-6), 0.3 + 0.01 * np.arange(71),
                                            state, R=0.1, terminal_weight="hold", jit=False)
    assert_same_plan(result.plan, reference, rtol=1e-7)
    # with max_incremental, gmrgp's incremental conditioning moves the one point (equal to conditioning afresh)
    assert result.incremental == (max_incremental > 0 and hasattr(p.posterior_, "replace_via_point"))
    # a via-point added and one moved at once: appended to the factor, and still the plan of a fresh posterior
    x_more, y_more = np.vstack([x_via, [[0.85]]]), np.vstack([moved, mean[2] + [0.1, 0.1]])
    y_more[1] += [0.02, 0.0]
    state = result.plan.states[5]
    result = p.update(0.35, state, x_more, y_more)
    reference = control.plan_from_posterior(letter_model.condition(x_more, y_more, 1e-6),
                                            0.35 + 0.01 * np.arange(66), state, R=0.1, terminal_weight="hold",
                                            jit=False)
    assert_same_plan(result.plan, reference, rtol=1e-7)
    assert result.incremental == (max_incremental > 0 and hasattr(p.posterior_, "replace_via_point"))


# ------------------------------------------------------------------ bad arguments


def test_bad_arguments_name_the_argument(model):
    with pytest.raises(TypeError, match="^model is a object without a condition"):
        control.RecedingPlanner(object(), TIMES)
    with pytest.raises(ValueError, match="^horizons is"):
        control.RecedingPlanner(model, TIMES, horizons=(100,))
    with pytest.raises(TypeError, match=r"^horizons\[\] must be an integer"):
        control.RecedingPlanner(model, TIMES, horizons=(300.5,))
    with pytest.raises(TypeError, match="^reachable is"):
        control.RecedingPlanner(model, TIMES, reachable=3)
    with pytest.raises(ValueError, match="^scale "):
        control.RecedingPlanner(model, TIMES, scale=-1.0)
    with pytest.raises(ValueError, match="^min_lead "):
        control.RecedingPlanner(model, TIMES, min_lead=-0.1)
    with pytest.raises(ValueError, match="^via_variance "):
        control.RecedingPlanner(model, TIMES, via_variance=-1.0)
    p = planner(model)
    with pytest.raises(ValueError, match="^state has shape"):
        p.update(0.0, np.zeros(3))
    with pytest.raises(ValueError, match="^t is -1"):
        p.update(-1.0, np.zeros(6))
    with pytest.raises(TypeError, match="^t must be a real number"):
        p.update("0", np.zeros(6))
    with pytest.raises(ValueError, match="^state contains non-finite"):
        p.update(0.0, np.full(6, np.nan))


def test_mogp_posterior_cycle_equals_a_fresh_plan():
    """The planner needs only condition/predict: gmrgp's MOGP works as the GMR-based GP does."""
    import warnings

    import gmrgp

    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(5, 100, random_state=1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a short hyperparameter search: not converged
        model = gmrgp.MOGP(n_kernels=2, mean="constant", lengthscales=0.3, noise_variance=1e-3).fit(x, y, max_iter=10)
    times = np.linspace(0.0, 1.0, 101)
    x_via = np.array([[0.0], [0.5], [1.0]])
    y_via = model.predict(x_via)[0] + [[0, 0], [0.3, 0.2], [0, 0]]
    p = control.RecedingPlanner(model, times, via_variance=1e-6, R=0.1, jit=False)
    first = p.update(0.0, np.r_[y_via[0], 0, 0], x_via, y_via)
    moved = y_via + [[0, 0], [0.05, 0], [0, 0]]
    result = p.update(0.2, first.plan.states[20], x_via, moved)
    assert result.replanned and result.switch_jump > 0
    # t = 0.2 is a time of the grid: the planner predicts at times[20:] (0.2 + 0.01 k up to rounding, which this
    # unconverged fit's ill-conditioned posterior amplifies to ~1e-9 of the controls' scale)
    reference = control.plan_from_posterior(model.condition(x_via, moved, 1e-6), times[20:],
                                            first.plan.states[20], R=0.1, terminal_weight="hold", jit=False)
    assert_same_plan(result.plan, reference, rtol=1e-7)
