# Ablation: the paper's contact-cloud memory instead of the measured lines of action
memory_mode: cloud
