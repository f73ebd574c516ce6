"""The paper's peg-in-hole task and its experiments, on top of the robot platform (which never imports them).

- :mod:`robots.peg.task`: the task — scenes, generated demonstrations, the via-point rule, the kinematic
  evaluation and its summaries, the task's constants.
- :mod:`robots.peg.judge`: a plan judged physically on the MuJoCo plant (insertion, jam, forces).
- :mod:`robots.peg.runs`: one robustness run per seed (draw, fit the learners, via-points, posteriors, plans,
  judges), from the learners and the planner it is given.
- One module per experiment on top of the runs: :mod:`robots.peg.frames` (task frames), :mod:`robots.peg.online`
  (re-planning while the scene moves), :mod:`robots.peg.tilted` (the tilted bore, full pose),
  :mod:`robots.peg.compliance` (perception error × clearance × precision on the contact plant).
- :mod:`robots.peg.stats`: the one reduction of a metric over runs (finite values, their statistics).
"""
