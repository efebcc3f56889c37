# Ablation: no joint refinement (the particle filter alone)
refine: false
