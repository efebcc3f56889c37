# Ablation: the estimator's friction coefficient below the simulator's (0.5)
mu: 0.4
