"""The paper's peg-in-hole task and its experiments, on top of the robot platform (which never imports them).

- :mod:`robots.peg.task`: the task — scenes, generated demonstrations, the via-point rule, the kinematic
  evaluation and its summaries, the task's constants.
- :mod:`robots.peg.judge`: a plan judged physically on the MuJoCo plant (insertion, jam, forces).
- :mod:`robots.peg.runs`: the one per-seed run (draw, fit the learners, via-points, posteriors, plans, judges) and
  its result, :class:`~robots.peg.runs.SeedRun`, from the learners and the planner it is given;
  :mod:`robots.peg.stats`: the one statistics helper of the summaries.
- One module per experiment on top of the runs (each returns a ``SeedRun``): :mod:`robots.peg.frames` (task
  frames), :mod:`robots.peg.online` (re-planning while the scene moves), :mod:`robots.peg.compliance` (perception
  error × clearance × precision on the contact plant); :mod:`robots.peg.tilted` (the tilted bore, full pose);
  :mod:`robots.peg.search` (the search beyond the chamfer: re-planning from contact);
  :mod:`robots.peg.franka` (the task through franky on franky-sim, judged physically, with ``would_stop``).
"""
