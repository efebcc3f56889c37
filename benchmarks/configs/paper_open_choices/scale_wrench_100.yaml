# The paper's method (--method paper) with one of the choices the paper leaves open changed: L_Gamma weighed a hundredth (scale_wrench 100).
# (docs/results/paper-method-open-choices). The rest is src/multiscope/estimator/methods/paper.yaml.
filter:
  n_opp_search: 60
scoring:
  scale_wrench: 100.0
ablations:
  memory_mode: cloud
refinement:
  refine: false
search:
  joint_search: false
