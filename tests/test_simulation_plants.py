"""simulate's one loop on every plant: a plant object with the small interface (robots.simulation.Plant) is driven
by the same loop as Pinocchio's ABA, and a divergence is the same error, with the same fields, on every plant."""

import numpy as np
import pinocchio as pin
import pytest

import robots
from robots.simulation import Plant, substeps

P0 = np.array([0.45, 0.0, 0.30])


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


class EulerPlant:
    """A trivial plant written from the equations alone: semi-implicit Euler on Pinocchio's ABA, a tool wrench
    through the world-aligned Jacobian, no contact, no damping."""

    def __init__(self, panda: robots.Panda, timestep: float):
        self.panda, self.timestep = panda, timestep

    def new_data(self, q, dq):
        return {"q": np.array(q, float), "dq": np.array(dq, float), "pin": self.panda.model.createData()}

    def step(self, data, tau, wrench):
        model, q, dq = self.panda.model, data["q"], data["dq"]
        u = np.array(tau, float)
        if wrench is not None:
            J = pin.computeFrameJacobian(model, data["pin"], q, self.panda.tool_frame_id,
                                         pin.LOCAL_WORLD_ALIGNED)
            u = u + J.T @ wrench
        dq = dq + self.timestep * pin.aba(model, data["pin"], q, dq, u)
        q = pin.integrate(model, q, self.timestep * dq)
        data["q"], data["dq"] = q, dq
        return q.copy(), dq.copy(), None


def test_a_plant_object_is_driven_by_simulate_and_agrees_with_aba_in_free_space(panda):
    """The same plan, controller and push on the trivial plant and on simulate's own ABA path (ABA on every step):
    the same trajectory to rounding, the same saturations and pushes logged; at 0.5 ms the plant's own step rules."""
    assert isinstance(EulerPlant(panda, 1e-3), Plant)  # the Protocol's members are there
    plan = robots.CartesianPlan.minimum_jerk(P0, P0 + [0.08, 0.05, -0.05], 0.6, stiffness=300.0)
    push = robots.Push([15.0, -10.0, 5.0], 0.2, 0.1, moment=[0.0, 0.5, 0.0])
    for dt in (1e-3, 5e-4):
        ref = robots.simulate(panda, plan, push=push, sim_dt=dt, reuse_acceleration=False, warn=False)
        got = robots.simulate(panda, plan, push=push, plant=EulerPlant(panda, dt), warn=False)
        assert got.sim_dt == dt and got.contacts is None
        np.testing.assert_allclose(got.q, ref.q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got.tau, ref.tau, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(got.external_force, ref.external_force)
        np.testing.assert_array_equal(got.saturated, ref.saturated)
        # and the push moved the tool: the loop applied the plant's wrench
        free = robots.simulate(panda, plan, plant=EulerPlant(panda, dt), warn=False)
        assert np.abs(got.tool_position - free.tool_position).max() > 1e-4


def test_a_plant_whose_timestep_does_not_divide_the_control_period_is_refused(panda):
    plan = robots.CartesianPlan.hold(P0, 0.01, stiffness=100.0)
    with pytest.raises(ValueError, match="plant's timestep"):
        robots.simulate(panda, plan, plant=EulerPlant(panda, 3e-4))
    assert substeps(1e-3, 2.5e-4) == 4
    with pytest.raises(TypeError, match="Plant"):
        robots.simulate(panda, plan, plant=object())


def _diverge(panda, plant):
    """A start at 4000 rad/s on every joint (|q̇|² beyond 1e8 (rad/s)²): the state is diverged after one step."""
    plan = robots.CartesianPlan.hold(P0, 0.05, stiffness=100.0)
    with pytest.raises(robots.SimulationDivergedError) as info:
        robots.simulate(panda, plan, q0=panda.q_home, dq0=np.full(7, 4000.0), plant=plant, warn=False)
    return info.value


def test_divergence_is_the_same_error_on_every_plant(panda):
    """On Pinocchio's ABA, on a plant object and on MuJoCo: the same error type, with the index of the integration
    step (of the plant's timestep), its time and the log up to the last finite control instant."""
    pytest.importorskip("mujoco")
    from robots.physics import MujocoPlant, PlantExtras

    plants = {"pinocchio": ("pinocchio", 1e-3), "plant object": (EulerPlant(panda, 5e-4), 5e-4),
              "mujoco": (MujocoPlant(panda, extras=PlantExtras.off()), 5e-4)}
    for name, (plant, dt) in plants.items():
        err = _diverge(panda, plant)
        assert type(err) is robots.SimulationDivergedError, name
        assert isinstance(err.log, robots.SimulationLog) and err.log.sim_dt == dt, name
        assert err.step == 1 and err.time == pytest.approx(dt), name
        assert len(err.log.t) == 1 and err.log.t[0] == 0.0, name  # the control instant before the diverged step
        assert f"at step {err.step}" in str(err) and "larger than 1e4 rad/s" in str(err), name
        assert (err.log.contacts is not None) == (name == "mujoco"), name  # the contact plant's log, as a run's
