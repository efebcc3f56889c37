# A lighter estimator for online use (estimate --follow): fewer SCOPE steps and refinement starts,
# no restarts of the refinement about the contacts and no joint search. Measured in docs/estimator.md
# ("Online"): 0.35-0.44 s median an update on 2 cores (2026-12-20), and how much less accurate it ends.
# The earlier preset (refine_restarts: 3, refine_prior_starts: 2) ended closer, at 1.75 s for its
# slowest tenth of updates (the README gives both).
filter:
  scope_steps: 10
refinement:
  refine_modes: 2
  refine_restarts: 0
  refine_prior_starts: 1
  refine_max_evaluations: 100
search:
  joint_search: false
