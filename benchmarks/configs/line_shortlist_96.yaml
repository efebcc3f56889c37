# The joint search's line shortlist before 2026-12-20: the 96 probe samples nearest both lines of action
# (docs/results/line-shortlist measures it against today's 400).
search:
  joint_search_line_shortlist: 96
