# The paper's method (--method paper) with one of the choices the paper leaves open changed: 200 object-pose particles per object instead of 60.
# (docs/results/paper-method-open-choices). The rest is src/multiscope/estimator/methods/paper.yaml.
filter:
  n_opp: 200
  n_opp_search: 200
ablations:
  memory_mode: cloud
refinement:
  refine: false
search:
  joint_search: false
