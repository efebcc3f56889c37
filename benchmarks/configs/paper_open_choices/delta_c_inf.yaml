# The paper's method (--method paper) with one of the choices the paper leaves open changed: memory dropout never fires (delta_c 1e6), the contact cloud is always kept.
# (docs/results/paper-method-open-choices). The rest is src/multiscope/estimator/methods/paper.yaml.
filter:
  n_opp_search: 60
  delta_c: 1000000.0
ablations:
  memory_mode: cloud
refinement:
  refine: false
search:
  joint_search: false
