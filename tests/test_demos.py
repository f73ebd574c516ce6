"""gmrgp.data.demos: the synthetic letter B, stacking and resampling demonstrations, their argument checks."""

import numpy as np
import pytest

import gmrgp


def test_letter_b_demos_are_realistic():
    demos = gmrgp.make_letter_b(5, 200, random_state=0)
    assert len(demos) == 5 and all(d.shape == (200, 2) for d in demos)
    stack = np.stack(demos)
    assert np.abs(stack).max() < 15 and np.ptp(stack[..., 1]) > 18  # about ±15, a tall letter
    spread = stack.std(0).mean()
    assert 0.2 < spread < 2.5  # demonstrations differ, but draw the same letter
    speed = np.linalg.norm(np.diff(stack, axis=1), axis=2) / 0.01
    assert (speed < 200).all()  # smooth: no jumps
    # the stroke slows down at its cusps: speed is far from constant
    assert speed.min(1).max() < 0.2 * speed.max(1).min()
    again = gmrgp.make_letter_b(5, 200, random_state=0)
    np.testing.assert_array_equal(stack, np.stack(again))


def test_stack_and_resample():
    a, b = np.random.default_rng(0).standard_normal((2, 50, 3))
    x, y = gmrgp.stack_demos([a, b], dt=0.02)
    assert x.shape == (100, 1) and y.shape == (100, 3)
    np.testing.assert_allclose(x[:50, 0], 0.02 * np.arange(1, 51))
    np.testing.assert_array_equal(x[:50], x[50:])
    np.testing.assert_array_equal(y[50:], b)
    line = np.linspace(0, 1, 30)[:, None] * [1.0, 2.0]
    (r,) = gmrgp.resample_demos([line], 101)
    np.testing.assert_allclose(r, np.linspace(0, 1, 101)[:, None] * [1.0, 2.0], atol=1e-12)
    with pytest.raises(ValueError, match="unequal lengths"):
        gmrgp.stack_demos([a, b[:40]])
    with pytest.raises(ValueError, match=r"demos\[1\] contains"):
        gmrgp.stack_demos([a, np.full((50, 3), np.nan)])


@pytest.mark.parametrize("timing_std", [0.15, 0.3, 0.5])
def test_letter_b_is_finite_and_continuous_for_every_seed(timing_std):
    def max_step(n_points, seed):
        stack = np.stack(gmrgp.make_letter_b(3, n_points, random_state=seed, timing_std=timing_std))
        assert np.isfinite(stack).all(), f"random_state={seed}"
        assert np.abs(stack).max() < 20, f"random_state={seed}"  # still the letter's box
        return np.linalg.norm(np.diff(stack, axis=1), axis=2).max()

    for seed in range(120):
        # the same seed draws the same stroke at any n_points: sampled 10 times finer, a continuous stroke takes
        # steps about 10 times shorter; a jump (a zero-length segment) would keep its length
        assert max_step(4000, seed) < 0.2 * max_step(400, seed), f"random_state={seed}"


def test_min_gaps_is_the_identity_when_the_gaps_are_wide_enough():
    from gmrgp.data.demos import _with_min_gaps

    rng = np.random.default_rng(0)
    floor = 0.25 / 3
    for _ in range(500):
        t = np.sort(np.clip(np.r_[0.0, 1 / 3, 2 / 3, 1.0] + np.r_[0, 0.4 * rng.standard_normal(2), 0], 0, 1))
        out = _with_min_gaps(t, floor)
        assert out[0] == 0.0 and out[-1] == 1.0
        assert np.diff(out).min() >= floor * (1 - 1e-12)
        if np.diff(t).min() >= floor:
            assert out is t  # bit for bit: the default outputs do not change
        else:  # wide gaps keep their order
            wide = np.diff(t) > floor
            assert np.all(np.diff(out)[wide] >= floor)
    # continuous at the boundary: a gap just below the floor moves the breakpoints by about as little
    t = np.array([0.0, 0.5, 0.5 + floor * (1 - 1e-9), 1.0])
    np.testing.assert_allclose(_with_min_gaps(t, floor), t, atol=1e-8)


@pytest.mark.parametrize(
    "kwargs, exc, name",
    [
        ({"timing_std": 0.6}, ValueError, "timing_std"), ({"timing_std": -0.1}, ValueError, "timing_std"),
        ({"timing_std": "0.1"}, TypeError, "timing_std"), ({"spatial_std": -1.0}, ValueError, "spatial_std"),
        ({"spatial_std": np.inf}, ValueError, "spatial_std"), ({"n_points": 5}, ValueError, "n_points"),
        ({"n_points": 50.5}, TypeError, "n_points"), ({"n_demos": 0}, ValueError, "n_demos"),
        ({"random_state": "x"}, TypeError, "random_state"), ({"random_state": 1.5}, TypeError, "random_state"),
    ],
)
def test_letter_b_arguments_named(kwargs, exc, name):
    with pytest.raises(exc, match=name):
        gmrgp.make_letter_b(**{"n_demos": 2, "n_points": 50, **kwargs})


def test_demo_helpers_name_the_argument():
    good = np.zeros((10, 2))
    ragged = [[0.0, 1.0]] * 5 + [[0.0]] * 5
    for call in (lambda: gmrgp.stack_demos([good, ragged]), lambda: gmrgp.resample_demos([good, ragged], 20)):
        with pytest.raises(ValueError, match=r"demos\[1\] is ragged"):
            call()
    with pytest.raises(TypeError, match=r"demos\[0\]"):
        gmrgp.stack_demos([[["a", "b"]] * 3])
    for dt, exc in ((np.inf, ValueError), (np.nan, ValueError), (0.0, ValueError), ("0.1", TypeError)):
        with pytest.raises(exc, match="dt"):
            gmrgp.stack_demos([good], dt=dt)
    with pytest.raises(TypeError, match="demos"):
        gmrgp.stack_demos(None)
    with pytest.raises(TypeError, match="n_points"):
        gmrgp.resample_demos([good], 2.5)
    with pytest.raises(ValueError, match="n_points"):
        gmrgp.time_input(0)

