"""gmrgp.Transformed (gmrgp.frames.transform): a posterior moved by a rigid transform."""

import warnings

import numpy as np
import pytest

import gmrgp


def test_transformed_posterior_is_equivariant_and_conditions_in_the_new_frame():
    demos = [np.column_stack([d, 0.1 * d[:, 0]]) for d in gmrgp.make_letter_b(4, 50, random_state=2)]
    x, y = gmrgp.stack_demos(demos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = gmrgp.GMRGP(gmrgp.GMR(gmrgp.GaussianMixture(4).fit(np.hstack([x, y]), n_demos=4), 1)).fit(
            x, y, max_iter=20)
    a = 0.7
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    p = np.array([0.3, -1.0, 2.0])
    moved = gmrgp.Transformed(gp, R, p)
    t = np.linspace(0.0, 0.5, 7)[:, None]
    (m0, c0), (m1, c1) = gp.predict(t), moved.predict(t)
    np.testing.assert_allclose(m1, m0 @ R.T + p, atol=1e-12)
    np.testing.assert_allclose(c1, R @ c0 @ R.T, atol=1e-12)
    y_new = m1[[1, 5]] + [0.5, 0.0, -0.5]
    noise = np.stack([np.diag([1e-3, 2e-3, 3e-3])] * 2)
    post = moved.condition(t[[1, 5]], y_new, noise)
    ref = gp.condition(t[[1, 5]], (y_new - p) @ R, R.T @ noise @ R)
    np.testing.assert_allclose(post.predict(t)[0], ref.predict(t)[0] @ R.T + p, atol=1e-10)
    joint = moved.predict(t, full_cov=True)[1]
    np.testing.assert_allclose(joint.reshape(7, 3, 7, 3)[2, :, 2], c1[2], atol=1e-12)
    with pytest.raises(ValueError, match="rotation must be a rotation matrix"):
        gmrgp.Transformed(gp, 2 * R, p).predict(t)

