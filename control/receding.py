"""Receding-horizon re-planning: when the scene changes, condition, predict and re-solve from the measured state.

A :class:`RecedingPlanner` holds a prior model (anything with ``condition`` and ``predict``), the time grid of the
task and the settings of :func:`~control.plan_from_posterior`. Each cycle (:meth:`RecedingPlanner.update`) takes
the current time, the measured state and, when perception reported, the via-points of the current situation; it
returns a :class:`ReplanResult` with the plan for the remaining horizon, starting from the measured state.

What a cycle costs: one ``condition`` of the prior on V via-points (or an incremental update), one
``predict`` at the T' + 1 remaining times and one solve of the compiled Riccati function of the padded horizon,
plus O(T' D³) numpy work for the precision. With ``reuse`` (the default) a cycle whose remaining horizon is the end
of the last one (via-points that moved only in value, a GP's covariance unchanged) reuses that cycle's work: the
model's conditioning set and prediction terms (``gmrgp.GMRGP``), the precisions and the Riccati recursion's factors,
so that the LQR runs only its affine pass and the rollout; a cycle whose posterior did not change (the via-points
as accepted, or moved only behind the current time) does not even predict: it plans the end of the last plan
(:func:`~control.posterior.tail_plan`). The plans are those from scratch, to rounding. Nothing
is built or compiled inside the loop: :meth:`prepare` compiles the Riccati functions of every horizon length once,
and later cycles pad the remaining horizon up to one of them (zero-cost steps after the end, exact). On the
peg-in-hole sizes (T = 300 steps of 10 ms, D = 3, 5 via-points, GMR-based GP), from scratch, the precision (T'
eigen-decompositions) and the conditioning dominate, the LQR solve itself is a
small part, and a cycle takes well under a tenth of a 20 ms (50 Hz) re-planning period on an unloaded machine;
``examples/bench_control.py`` measures it as a ratio to the period and to one LQR solve of the same run. A cycle
whose via-points did not change (or changed only in the past) skips the conditioning.

Continuity at a switch: the new plan starts from the measured state x at time t, so its first control is the
optimal control from x. If the via-points did not change and x lies on the old plan (the time grids aligned), the
new plan is the rest of the old one (the tail of an optimal plan is optimal) and the commanded control does not
jump (zero up to rounding). When the scene changes, the jump is the change of the optimal first control from x,
which is affine in the change of the tracked reference: for via-points moved by δ at fixed times and noises (the
posterior covariance, hence Q and the gains, do not change), the jump is exactly linear in δ. The stated bound,

    ‖Δu‖ ≤ ‖K_0,pos‖ · max_t ‖Δm(t)‖ + ‖K_0,vel‖ · max_t ‖Δṁ(t)‖ + max_t ‖Δm̈(t)‖     (switch bound)

(K_0: the first gains of the new plan; Δm, Δṁ, Δm̈: the change of the posterior mean and of its first two
derivatives over the remaining horizon) is what a perfect tracker of the new mean would need: the first control
weighs the future reference with weights that sum to the position gain (shifting the reference and the state
together changes nothing for a double integrator). It is checked by the tests on moved via-points before, near and
after the switch, not proven for every precision. ``ReplanResult.switch_jump`` reports ‖Δu‖ at every switch, so a
controller can blend over a few milliseconds when it is too large, and ``min_lead`` keeps via-points just ahead
from moving. The current state does not enter as a via-point: continuity comes from starting the LQR at the
measured state instead.
"""

from __future__ import annotations

import inspect
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from ._checks import flag, float_array, integer, real
from .lqr import RiccatiFunctionInfo, TrackingLQR, TrackingPlan
from .posterior import (
    checked_prediction,
    precision_from_covariance,
    predict_pair,
    tail_plan,
    tracking_plan,
    uniform_times,
)
from .settings import UNSET, PlanSettings, renamed_keyword, resolve_settings
from .systems import DoubleIntegrator

__all__ = ["ConditionableModel", "CycleTimings", "PlanStatus", "RecedingPlanner", "ReplanResult"]

_PAST_RTOL = 1e-9  # a via-point earlier than t − _PAST_RTOL · dt is in the past


class ConditionableModel(Protocol):
    """What :class:`RecedingPlanner` needs of a model (e.g. ``gmrgp.GMRGP``, ``gmrgp.MOGP``).

    ``condition(x_via (V, 1), y_via (V, D), via_variance)`` returns a new posterior with ``predict(x (N, 1)) ->
    (mean (N, D), cov (N, D, D))``. Optionally the posterior has ``replace_via_point(index, x_via (1, 1),
    y_via (1, D), via_variance)`` returning a new posterior in which via-point ``index`` moved (to the end of
    its list); then ``condition`` on a posterior adds via-points to those it holds.
    """

    def condition(self, x_via: np.ndarray, y_via: np.ndarray, via_variance=None): ...

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class PlanStatus(str, Enum):
    """What a cycle did (compares equal to its string value)."""

    REPLANNED = "replanned"  # a new plan from the measured state
    NO_UPDATE = "no update"  # perception gave nothing: the last plan is kept
    REJECTED = "rejected"  # the update was invalid or unreachable, or planning failed: the last plan is kept
    FINISHED = "finished"  # less than one step of the horizon is left: the last plan is kept


@dataclass(frozen=True)
class CycleTimings:
    """Seconds spent in the parts of a cycle (0 for a part that did not run)."""

    condition_s: float = 0.0
    predict_s: float = 0.0
    solve_s: float = 0.0


@dataclass(frozen=True)
class ReplanResult:
    """The outcome of one :meth:`RecedingPlanner.update`.

    Attributes
    ----------
    plan : TrackingPlan or None
        The plan to follow: the new one when ``status`` is ``REPLANNED``, else the last feasible plan (None if
        there has been none yet). Its ``times[0]`` is the time it starts from.
    status : PlanStatus
    latency : float
        Wall time of the whole cycle, seconds.
    reasons : tuple of str
        Why an update was rejected, kept, or partly ignored (empty when everything was used).
    time : float
        The cycle's time t.
    switch_jump : float
        ‖u_new(t) − u_old(t, x)‖: the change of the commanded control at the switch (NaN without a switch).
    ignored_via_points : tuple of int
        Indices (in the update) of via-points in the past whose change was ignored (the accepted one kept) or
        that were dropped.
    incremental : bool
        Whether the posterior was updated incrementally (``replace_via_point`` / ``condition`` on the last
        posterior) instead of conditioning the prior from scratch.
    timings : CycleTimings
    cpu_time : float
        CPU time of this thread over the whole cycle (``time.thread_time``), seconds: what the cycle cost when the
        thread was pre-empted (``latency`` then includes the wait).
    """

    plan: TrackingPlan | None
    status: PlanStatus
    latency: float
    reasons: tuple[str, ...] = ()
    time: float = math.nan
    switch_jump: float = math.nan
    ignored_via_points: tuple[int, ...] = ()
    incremental: bool = False
    timings: CycleTimings = field(default_factory=CycleTimings)
    cpu_time: float = math.nan

    @property
    def replanned(self) -> bool:
        """Whether this cycle made a new plan."""
        return self.status is PlanStatus.REPLANNED


class _Rejected(Exception):
    """An update that cannot be used; its message goes into ``ReplanResult.reasons``."""


def _check_model(model, name: str) -> None:
    """TypeError naming ``name`` unless ``model`` is an object with ``condition`` and ``predict`` (a class itself,
    e.g. ``gmrgp.GMRGP`` instead of a fitted one, is refused by name rather than failing on its first call)."""
    if isinstance(model, type):
        raise TypeError(f"{name} must be a fitted model (an instance), got the class {model.__module__}."
                        f"{model.__qualname__} itself: construct and fit it first")
    for method in ("condition", "predict"):
        if not callable(getattr(model, method, None)):
            raise TypeError(f"{name} is a {type(model).__name__} without a {method} method")
        try:
            params = inspect.signature(getattr(model, method)).parameters.values()
        except (TypeError, ValueError):  # a builtin without a signature: nothing to check
            continue
        needed = [p.name for p in params if p.kind is p.KEYWORD_ONLY and p.default is p.empty]
        if needed:
            raise TypeError(f"{name}.{method} needs the keyword argument(s) {needed}, which the planner does not "
                            f"pass: give {name} a model of x alone (a task-parameterized model at its frames, e.g. "
                            "model.at_frames(frames))")


class RecedingPlanner:
    """Re-plans the rest of a motion from the measured state whenever perception reports the via-points.

    Parameters
    ----------
    model : object with ``condition`` and ``predict``
        The prior (e.g. a fitted ``gmrgp.GMRGP``), used only through ``condition``, ``predict`` and, when its
        posteriors have it, ``replace_via_point`` (see :class:`ConditionableModel`).
    times : array-like, shape (T+1,) or (T+1, 1)
        Uniform time grid of the whole task (s); the plans end at ``times[-1]`` (to within dt / 2).
    settings : PlanSettings, optional
        The plan settings (the same object :func:`~control.plan_from_posterior` takes); then none of ``R`` ...
        ``jit`` may be given.
    via_variance : float, optional
        Variance of every via-point (m²), passed to ``condition``; None: the model's default. (Formerly
        ``noise_variance``, which still works with a DeprecationWarning.)
    R, scale, min_variance, max_precision, velocity_precision, terminal_weight, order, jit
        As in :func:`~control.plan_from_posterior`; without ``settings``, ``terminal_weight`` defaults to "hold".
    horizons : sequence of int, optional
        Horizon lengths (steps) to compile; a cycle with T' steps left uses the smallest length >= T', padded.
        Default: (T,), one compiled function. More lengths make late cycles cheaper but cost one compilation each
        in :meth:`prepare`.
    reachable : callable, optional
        ``reachable(y_via (V', D)) -> bool array (V',)`` for the via-points still ahead: an update with an
        unreachable one is rejected (the last feasible plan is kept). Default: every point is reachable.
    min_lead : float, default 0.0
        Seconds: a via-point less than this far ahead of the current time counts as in the past (a change that
        close would need an abrupt motion); 0 keeps only the past proper.
    max_incremental : int, default 0
        When the posterior has ``replace_via_point``, up to this many moved via-points are updated incrementally
        (and added ones appended with ``condition`` on the posterior); more, and the prior is conditioned from
        scratch. Default 0: at a handful of via-points a GMR-based GP conditioned from scratch was measured
        faster than moving one point (``examples/bench_control.py`` prints both); raise it for many via-points.
    reuse : bool, default True
        Reuse the last cycle's work where the remaining horizon's is the same (a GP's covariance does not depend on
        the via-points' values): the precisions of covariances equal to the end of the last ones, and the Riccati
        recursion's factors of those precisions (``TrackingLQR.solve(factor_cache=)``), so that a cycle runs only
        the reference's affine pass and the rollout. The plans are those of a cycle from scratch (to rounding:
        tested to 1e-10 relative). False: every cycle from scratch (a reference for benchmarks).

    Attributes
    ----------
    plan_ : TrackingPlan or None
        The last feasible plan.
    posterior_ : object or None
        The posterior it was planned from.
    x_via_, y_via_ : ndarray or None
        The via-points it was conditioned on, shapes (V, 1) and (V, D).
    riccati_functions_ : tuple of RiccatiFunctionInfo
        The compiled functions (after :meth:`prepare`).
    n_cycles_ : int
        Cycles run.
    """

    def __init__(self, model: ConditionableModel, times: ArrayLike, *, settings: PlanSettings | None = None,
                 via_variance: float | None = None, R: ArrayLike = UNSET, scale: float = UNSET,
                 min_variance: float = UNSET, max_precision: float = UNSET, velocity_precision: float = UNSET,
                 terminal_weight: ArrayLike | str | None = UNSET, order: int = UNSET,
                 horizons: tuple[int, ...] | None = None,
                 reachable: Callable[[np.ndarray], ArrayLike] | None = None, min_lead: float = 0.0,
                 max_incremental: int = 0, jit: bool | None = UNSET, noise_variance: float | None = UNSET,
                 reuse: bool = True):
        via_variance = renamed_keyword("noise_variance", "via_variance", noise_variance, via_variance,
                                       "RecedingPlanner")
        _check_model(model, "model")
        if reachable is not None and not callable(reachable):
            raise TypeError(f"reachable is a {type(reachable).__name__}, expected a callable or None")
        given = {"R": R, "scale": scale, "min_variance": min_variance, "max_precision": max_precision,
                 "velocity_precision": velocity_precision, "terminal_weight": terminal_weight, "order": order,
                 "jit": jit}
        if settings is None and terminal_weight is UNSET:
            given["terminal_weight"] = "hold"  # the re-planner's default: stay stiff at the end
        self.settings = settings = resolve_settings(settings, given, "RecedingPlanner")
        self.model = model
        self.times, self.dt = uniform_times(times)
        T = self.times.shape[0] - 1
        self.via_variance = None if via_variance is None else real(via_variance, "via_variance", non_negative=True)
        precision_from_covariance(np.ones((1, 1, 1)), settings.scale, settings.min_variance, settings.max_precision,
                                  velocity_precision=settings.velocity_precision, order=settings.order)  # validates
        self.R, self.scale, self.min_variance = settings.R, settings.scale, settings.min_variance
        self.max_precision, self.velocity_precision = settings.max_precision, settings.velocity_precision
        self.terminal_weight = settings.terminal_weight
        self.order = integer(settings.order, "order", minimum=1)
        if horizons is None:
            horizons = (T,)
        if isinstance(horizons, (str, bytes)) or not hasattr(horizons, "__iter__"):
            raise TypeError(f"horizons is a {type(horizons).__name__}, expected a sequence of integers")
        self.horizons = tuple(sorted({integer(h, "horizons[]", minimum=1) for h in horizons}))
        if not self.horizons or self.horizons[-1] < T:
            raise ValueError(f"horizons is {self.horizons}, expected at least one length >= T = {T} (steps of times)")
        self.reachable = reachable
        self.min_lead = real(min_lead, "min_lead", non_negative=True)
        self.max_incremental = integer(max_incremental, "max_incremental", minimum=0)
        self.reuse = flag(reuse, "reuse")
        self.jit = settings.jit
        self.plan_: TrackingPlan | None = None
        self.posterior_ = None
        self.x_via_: np.ndarray | None = None
        self.y_via_: np.ndarray | None = None
        self.riccati_functions_: tuple[RiccatiFunctionInfo, ...] = ()
        self.n_cycles_ = 0
        self._lqr: TrackingLQR | None = None
        self._n_outputs: int | None = None
        self._model_index: list[int] = []  # accepted via-point i is via-point _model_index[i] of posterior_
        self._hold_cache: dict = {}
        self._precision_cache: dict = {}  # the last covariances and precisions (tracking_plan)
        self._factor_cache: dict = {}  # the recursion's factors of the last full solve (TrackingLQR.solve)
        self._last_update_time: float | None = None
        self._rows_of: list[tuple] = []  # the last three (x, y, rows as lists) of _rows

    @property
    def noise_variance(self) -> float | None:
        """Deprecated name of :attr:`via_variance`."""
        import warnings

        warnings.warn("RecedingPlanner.noise_variance is deprecated, use via_variance", DeprecationWarning,
                      stacklevel=2)
        return self.via_variance

    # ------------------------------------------------------------------ set-up
    def prepare(self) -> RecedingPlanner:
        """Compile the Riccati function of every horizon length now (before the control loop); returns self.

        Learns the output dimension D from one prior prediction at ``times[0]``. Called by the first
        :meth:`update` if not called before (then that cycle pays the compilation).
        """
        if self._lqr is None:
            mean, _ = checked_prediction(1, *predict_pair(self.model, self.times[:1, None]))
            self._n_outputs = mean.shape[1]
            lqr = TrackingLQR(DoubleIntegrator(self._n_outputs, self.dt, order=self.order), self.R, jit=self.jit)
            if lqr.R.ndim == 3:
                raise ValueError("R is time-varying; a receding planner needs one R for every horizon")
            self.riccati_functions_ = tuple(lqr.prepare(h, reuse=self.reuse) for h in self.horizons)
            self._lqr = lqr
        return self

    @property
    def n_states(self) -> int:
        """Entries of the state (order · D); known after :meth:`prepare`."""
        if self._n_outputs is None:
            raise RuntimeError("the planner is not prepared: call prepare() (or update) first")
        return self.order * self._n_outputs

    # ------------------------------------------------------------------ one cycle
    def update(self, t: float, state: ArrayLike, x_via: ArrayLike | None = None,
               y_via: ArrayLike | None = None, *, prior: ConditionableModel | None = None) -> ReplanResult:
        """One re-planning cycle at time ``t`` from the measured ``state``.

        Parameters
        ----------
        t : float
            Current time (s), >= ``times[0]``.
        state : array-like, shape (order · D,)
            Measured state [positions, velocities, ...] at t; the new plan starts from it.
        x_via : array-like, shape (V, 1), optional
            Times of the via-points of the current situation; None (with ``y_via`` None): no perception update.
        y_via : array-like, shape (V, D), optional
            Their positions.
        prior : object with ``condition`` and ``predict``, optional
            A new prior for this and later cycles (e.g. a task-parameterized model at the perceived frames,
            built by the caller), with the same output dimension: the via-points are conditioned on it from
            scratch. Nothing is compiled: the padded horizons of :meth:`prepare` serve it. Without via-points, the
            accepted ones are used. It replaces :attr:`model` only if the cycle re-plans; with a ``reachable``
            check, its posterior mean over the remaining horizon must be reachable too.

        Returns
        -------
        ReplanResult
            A new plan (``REPLANNED``) or the last feasible plan with the reasons (``NO_UPDATE``, ``REJECTED``,
            ``FINISHED``). Once a set of via-points has been accepted, via-points before t + ``min_lead`` that
            changed are ignored (the accepted ones kept) and reported; a new one there is dropped and reported.

        Raises
        ------
        TypeError, ValueError
            For a wrong ``t`` or ``state`` (a programming error, not a fault of perception). Faults of the
            via-points or of planning never raise: they are reported in the result.
        """
        start, cpu = time.perf_counter(), time.thread_time()
        self.prepare()
        t, state = self._checked_time_and_state(t, state)
        self.n_cycles_ += 1

        def kept(status: PlanStatus, reasons: tuple[str, ...], ignored=(), timings=CycleTimings()) -> ReplanResult:
            return ReplanResult(self.plan_, status, time.perf_counter() - start, reasons, t, math.nan,
                                tuple(ignored), False, timings, time.thread_time() - cpu)

        if prior is not None:
            _check_model(prior, "prior")
        steps = int(round((self.times[-1] - t) / self.dt))
        if steps < 1:
            return kept(PlanStatus.FINISHED, (f"t = {t:.6g} s is within dt / 2 of the end of the horizon",))
        if prior is not None:
            if x_via is None and y_via is None:
                if self.x_via_ is None:
                    return kept(PlanStatus.REJECTED, ("a new prior without via-points, and none accepted yet; "
                                                      "last plan kept",))
                x_via, y_via = self.x_via_, self.y_via_  # a new prior for the accepted via-points
        if x_via is None and y_via is None:
            since = ("never" if self._last_update_time is None
                     else f"{t - self._last_update_time:.3g} s ago")
            return kept(PlanStatus.NO_UPDATE, (f"no perception update (the last one: {since}); last plan kept",))
        self._last_update_time = t
        timings = {"condition_s": 0.0, "predict_s": 0.0, "solve_s": 0.0}
        ignored: list[int] = []
        reasons: list[str] = []
        try:
            xv, yv = self._checked_via(x_via, y_via)
            xv, yv, ignored, reasons = self._without_past_changes(t, xv, yv)
            self._check_reachable(t, xv, yv)
            posterior, model_index, incremental, plan = self._replan(t, steps, state, xv, yv, timings, prior)
        except _Rejected as exc:
            return kept(PlanStatus.REJECTED, tuple(reasons) + (f"{exc}; last feasible plan kept",), ignored,
                        CycleTimings(**timings))
        jump = self._switch_jump(t, state, plan)
        self.plan_, self.posterior_, self.x_via_, self.y_via_ = plan, posterior, xv, yv
        self._model_index = model_index
        if prior is not None:
            self.model = prior
        return ReplanResult(plan, PlanStatus.REPLANNED, time.perf_counter() - start, tuple(reasons), t, jump,
                            tuple(ignored), incremental, CycleTimings(**timings), time.thread_time() - cpu)

    # ------------------------------------------------------------------ parts of a cycle
    def _checked_time_and_state(self, t: float, state: ArrayLike) -> tuple[float, np.ndarray]:
        """t as a float >= times[0] and state as a finite float array (order · D,): a programming error otherwise."""
        t = real(t, "t")
        if t < self.times[0] - _PAST_RTOL * self.dt:
            raise ValueError(f"t is {t}, expected a time >= times[0] = {self.times[0]}")
        state = float_array(state, "state")
        if state.shape != (self.n_states,):
            raise ValueError(f"state has shape {state.shape}, expected ({self.n_states},)")
        if not all(map(math.isfinite, state.tolist())):  # a few floats: Python beats numpy's per-call overhead
            raise ValueError("state contains non-finite values")
        return t, state

    def _replan(self, t: float, steps: int, state: np.ndarray, xv: np.ndarray, yv: np.ndarray,
                timings: dict[str, float], prior=None) -> tuple[object, list[int], bool, TrackingPlan]:
        """Condition (``prior``, when given, from scratch), predict the ``steps`` + 1 remaining times and solve
        from ``state``; fills ``timings``.

        Returns (posterior, model index, incremental, plan); a failure of any part is a fault (``_Rejected``).
        """
        clock = time.perf_counter()
        if prior is None:
            posterior, model_index, incremental = self._posterior(xv, yv)
        else:
            posterior, model_index, incremental = self._conditioned(prior, xv, yv), list(range(xv.shape[0])), False
        timings["condition_s"] = time.perf_counter() - clock
        horizon = next(h for h in self.horizons if h >= steps)
        start = self.times.shape[0] - 1 - steps
        on_grid = abs(self.times[start] - t) <= _PAST_RTOL * self.dt
        if on_grid and prior is None and posterior is self.posterior_:
            plan = self._tail_plan(start, state, horizon, timings)
            if plan is not None:
                return posterior, model_index, incremental, plan
        plan_times = t + self.dt * np.arange(steps + 1)
        if on_grid:  # t on the grid: predict at the grid's own times,
            plan_times = self.times[start:]  # the same from cycle to cycle (a model may keep what they cost)
        clock = time.perf_counter()
        try:
            mean, cov = checked_prediction(steps + 1, *predict_pair(posterior, plan_times[:, None]))
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise _Rejected(f"the posterior's prediction is unusable: {exc}") from None
        if prior is not None:
            if mean.shape[1] != self._n_outputs:
                raise _Rejected(f"the new prior has {mean.shape[1]} outputs, expected {self._n_outputs}")
            self._check_reachable(t, plan_times[:, None], mean, "the new prior's mean at t = ")
        timings["predict_s"] = time.perf_counter() - clock
        clock = time.perf_counter()
        try:
            plan = tracking_plan(self._lqr, plan_times, mean, cov, state, scale=self.scale,
                                  min_variance=self.min_variance, max_precision=self.max_precision,
                                  velocity_precision=self.velocity_precision,
                                  terminal_weight=self.terminal_weight, horizon=horizon,
                                  hold_cache=self._hold_cache,
                                  precision_cache=self._precision_cache if self.reuse else None,
                                  factor_cache=self._factor_cache if self.reuse else None)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise _Rejected(f"planning failed: {exc}") from None
        timings["solve_s"] = time.perf_counter() - clock
        return posterior, model_index, incremental, plan

    def _tail_plan(self, start: int, state: np.ndarray, horizon: int, timings: dict[str, float]) -> TrackingPlan | None:
        """With ``reuse``, the plan from ``state`` at ``times[start]`` for the last cycle's posterior, from the end of
        the last plan when it was planned on the grid (:func:`~control.posterior.tail_plan`: no prediction, the
        precisions judged as from scratch); None when it cannot serve (then the cycle predicts)."""
        old = self.plan_
        if not self.reuse or old is None:
            return None
        last = int(round((float(old.times[0]) - self.times[0]) / self.dt))
        if not 0 <= last <= start or self.times[last] != old.times[0]:  # (an off-grid plan starts elsewhere)
            return None
        clock = time.perf_counter()
        try:
            plan = tail_plan(self._lqr, old, start - last, state, self.times[start], scale=self.scale,
                             min_variance=self.min_variance, max_precision=self.max_precision,
                             velocity_precision=self.velocity_precision,
                             terminal_weight=self.terminal_weight, horizon=horizon, hold_cache=self._hold_cache,
                             precision_cache=self._precision_cache, factor_cache=self._factor_cache)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise _Rejected(f"planning failed: {exc}") from None
        timings["solve_s"] = time.perf_counter() - clock
        return plan

    def _checked_via(self, x_via, y_via) -> tuple[np.ndarray, np.ndarray]:
        """Via-points as float arrays (V, 1) and (V, D), finite; a fault of perception otherwise."""
        if x_via is None or y_via is None:
            raise _Rejected(f"{'x_via' if x_via is None else 'y_via'} is None but the other is not")
        try:
            xv, yv = float_array(x_via, "x_via"), float_array(y_via, "y_via")
        except (TypeError, ValueError) as exc:
            raise _Rejected(str(exc)) from None
        if xv.ndim == 1:
            xv = xv[:, None]
        D = self._n_outputs
        if xv.ndim != 2 or xv.shape[1] != 1 or xv.shape[0] == 0:
            raise _Rejected(f"x_via has shape {xv.shape}, expected (V, 1) with V >= 1 (times)")
        if yv.shape != (xv.shape[0], D):
            raise _Rejected(f"y_via has shape {yv.shape}, expected ({xv.shape[0]}, {D})")
        for name, a in (("x_via", xv), ("y_via", yv)):
            if not all(map(math.isfinite, a.ravel().tolist())):  # a few floats: Python beats numpy's overhead
                bad = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
                raise _Rejected(f"{name}[{bad}] contains non-finite values")
        return xv, yv

    def _without_past_changes(self, t: float, xv: np.ndarray, yv: np.ndarray):
        """Keep the accepted version of every via-point before t (+ min_lead) that changed; drop new ones there.

        The first accepted set is taken whole. Via-points are matched by index when the count is unchanged, else
        by value. (A few via-points: compared as Python floats, cheaper than numpy's per-call overhead.)
        """
        cutoff = t + self.min_lead - _PAST_RTOL * self.dt
        past = [x < cutoff for x in xv[:, 0].tolist()]
        if not any(past) or self.x_via_ is None:  # the first set is taken whole: there is nothing to change
            return xv, yv, [], []
        accepted = (self.x_via_, self.y_via_)
        rows, old_rows = self._rows(xv, yv), self._rows(*accepted)
        same_count = len(old_rows) == len(rows)
        if same_count:  # only the past via-points that changed need a look
            past = [p and row != old for p, row, old in zip(past, rows, old_rows)]
            if not any(past):
                return xv, yv, [], []  # the past ones as accepted: nothing to keep or drop
        xv, yv = xv.copy(), yv.copy()
        keep = [True] * len(rows)
        ignored, reasons = [], []
        within = " or within min_lead" if self.min_lead else ""
        for i in (i for i, p in enumerate(past) if p):
            row = rows[i]
            if same_count:
                xv[i], yv[i] = accepted[0][i], accepted[1][i]
                if old_rows[i][0] >= cutoff:  # moved from the future into the past
                    reasons.append(f"via-point {i} moved to t = {row[0]:.6g} s, before the current time"
                                   f"{' + min_lead' if self.min_lead else ''}: ignored, the accepted one kept")
                else:
                    reasons.append(f"via-point {i} (t = {row[0]:.6g} s) is in the past{within}: its change is "
                                   "ignored")
                ignored.append(i)
            else:
                if row in old_rows:
                    continue
                keep[i] = False
                ignored.append(i)
                reasons.append(f"via-point {i} (t = {row[0]:.6g} s) is new and in the past{within}: dropped")
        if not any(keep):
            raise _Rejected("every via-point of the update is in the past")
        rows = [old_rows[i] if same_count and p else row for i, (p, row) in enumerate(zip(past, rows)) if keep[i]]
        if not all(keep):
            xv, yv = xv[keep], yv[keep]
        self._rows_of = [(xv, yv, rows)] + self._rows_of[:2]
        return xv, yv, ignored, reasons

    def _rows(self, xv: np.ndarray, yv: np.ndarray) -> list[list[float]]:
        """Via-points as rows [x, y] of Python floats, computed once per pair of arrays (the last three pairs are
        kept: the update's and the accepted ones)."""
        for x, y, rows in self._rows_of:
            if x is xv and y is yv:
                return rows
        rows = np.hstack((xv, yv)).tolist()
        self._rows_of = [(xv, yv, rows)] + self._rows_of[:2]
        return rows

    def _check_reachable(self, t: float, xv: np.ndarray, yv: np.ndarray, what: str = "via-point ") -> None:
        if self.reachable is None:
            return
        ahead = np.flatnonzero(xv[:, 0] >= t + self.min_lead - _PAST_RTOL * self.dt)
        if ahead.size == 0:
            return
        try:
            ok = np.asarray(self.reachable(yv[ahead]), dtype=bool).reshape(-1)
        except Exception as exc:  # a user callback: report whatever it raised as a fault of this update
            raise _Rejected(f"reachable raised {type(exc).__name__}: {exc}") from None
        if ok.shape not in ((1,), (ahead.size,)):
            raise _Rejected(f"reachable returned {ok.size} values, expected {ahead.size} (one per via-point ahead)")
        bad = ahead[~np.broadcast_to(ok, ahead.shape)]
        if bad.size:
            shown = bad if what == "via-point " else bad[:3]
            where = ", ".join(f"{i if what == 'via-point ' else f'{xv[i, 0]:.3g} s'} at "
                              f"{np.array2string(yv[i], precision=4)}" for i in shown)
            raise _Rejected(f"{what}{where} is unreachable")

    def _posterior(self, xv: np.ndarray, yv: np.ndarray):
        """The posterior for the via-points: reused, updated incrementally when the model can, or from scratch."""
        noise = self.via_variance
        previous = self.posterior_
        try:
            if previous is not None and self.x_via_ is not None:
                n_old = self.x_via_.shape[0]
                grows = xv.shape[0] >= n_old
                changed = [i for i, (row, old) in enumerate(zip(self._rows(xv, yv)[:n_old],
                                                                self._rows(self.x_via_, self.y_via_))) if row != old] \
                    if grows else None
                if grows and not changed and xv.shape[0] == n_old:
                    return previous, list(self._model_index), False
                if grows and hasattr(previous, "replace_via_point") and len(changed) <= self.max_incremental:
                    posterior, index = previous, list(self._model_index)
                    for i in changed:
                        j = index[i]
                        posterior = posterior.replace_via_point(j, xv[i : i + 1], yv[i : i + 1], noise)
                        index = [k - 1 if k > j else k for k in index]  # the moved point goes last
                        index[i] = n_old - 1
                    if xv.shape[0] > n_old:
                        posterior = posterior.condition(xv[n_old:], yv[n_old:], noise)
                        index += list(range(n_old, xv.shape[0]))
                    return posterior, index, True
            return self._conditioned(self.model, xv, yv), list(range(xv.shape[0])), False
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise _Rejected(f"conditioning on the via-points failed: {exc}") from None

    def _conditioned(self, model, xv: np.ndarray, yv: np.ndarray):
        """``model`` conditioned on the via-points from scratch; a failure is a fault (``_Rejected``)."""
        try:
            return model.condition(xv, yv, self.via_variance)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            raise _Rejected(f"conditioning on the via-points failed: {exc}") from None

    def _switch_jump(self, t: float, state: np.ndarray, plan: TrackingPlan) -> float:
        """‖u_new(t) − u_old(t, x)‖, the old plan's feedback control at the measured state (NaN if none)."""
        old = self.plan_
        if old is None:
            return math.nan
        k = int(math.floor((t - old.times[0]) / old.dt + 1e-6))
        if not 0 <= k < old.horizon:
            return math.nan
        deviation = (state - old.states[k]).tolist()  # a few floats: Python beats numpy's per-call overhead
        jump = [new - u + sum(g * d for g, d in zip(row, deviation))  # u_new − u_old(x), u_old(x) = u − K (x − x*)
                for new, u, row in zip(plan.controls[0].tolist(), old.controls[k].tolist(), old.gains[k].tolist())]
        return math.sqrt(sum(j * j for j in jump))

    def __repr__(self) -> str:
        return (f"RecedingPlanner({type(self.model).__name__}, T={self.times.shape[0] - 1}, dt={self.dt:g}, "
                f"horizons={self.horizons}, cycles={self.n_cycles_})")
