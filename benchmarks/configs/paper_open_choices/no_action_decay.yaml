# The paper's method (--method paper) with one of the choices the paper leaves open changed: every action starts from the first action's motion noise (noise_action_decay 1).
# (docs/results/paper-method-open-choices). The rest is src/multiscope/estimator/methods/paper.yaml.
filter:
  n_opp_search: 60
  noise_action_decay: 1.0
ablations:
  memory_mode: cloud
refinement:
  refine: false
search:
  joint_search: false
