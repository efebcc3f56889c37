# A lighter estimator for online use (estimate --follow): fewer SCOPE steps and refinement starts,
# no restarts of the refinement about the contacts (refine_restarts: 3 brings them back, at up to
# 3 s an update) and no joint search (1-2 s an update). Measured in the README ("Online"): every
# update within 1 s on 2 cores, and how much less accurate it ends.
scope_steps: 10
refine_modes: 2
refine_restarts: 0
refine_prior_starts: 1
refine_max_evaluations: 100
joint_search: false
