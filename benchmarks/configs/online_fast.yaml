# A lighter estimator for online use (estimate --follow): fewer refinement starts and SCOPE steps,
# and no joint search (it takes 1-2 s an update). Measured in the README ("Online"): 0.95 s median
# per update, 0.22 / 0.16 cm noiseless.
scope_steps: 10
refine_modes: 2
refine_restarts: 3
refine_prior_starts: 2
refine_max_evaluations: 100
joint_search: false
