# A lighter estimator for online use (estimate --follow): fewer refinement starts and SCOPE steps.
# Measured against the defaults in the README ("Online"): 0.95 s median per update, 0.22 / 0.16 cm.
scope_steps: 10
refine_modes: 2
refine_restarts: 3
refine_prior_starts: 2
refine_max_evaluations: 100
