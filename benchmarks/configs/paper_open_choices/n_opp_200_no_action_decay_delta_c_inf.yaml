# The paper's method (--method paper) with one of the choices the paper leaves open changed: 200 particles, no decay of the motion noise, no memory dropout.
# (docs/results/paper-method-open-choices). The rest is src/multiscope/estimator/methods/paper.yaml.
filter:
  n_opp: 200
  n_opp_search: 200
  noise_action_decay: 1.0
  delta_c: 1000000.0
ablations:
  memory_mode: cloud
refinement:
  refine: false
search:
  joint_search: false
