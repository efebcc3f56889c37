# The estimator without the joint search (estimator/joint_search.py): the filter's modes alone are refined.
joint_search: false
