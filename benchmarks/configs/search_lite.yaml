# The joint search at half its candidates and two thirds of its iterations (200 x 10 instead of 400 x 15):
# about a third of its time. A measured point between the defaults and online_fast.yaml
# (docs/results/noise-honest-search-lite, docs/results/update-speed).
search:
  joint_search_candidates: 200
  joint_search_iterations: 10
