format: multiscope.world
version: 1
name: realistic-setup1
description: calibrated Pandas, Franka's wrench estimate, real objects; each magnitude's
  source in a comment
base_residual:
  enabled: true
  translation_rms_m: 0.003
  rotation_rms_deg: 0.2
  setup_seed: 1
joint_offsets:
  enabled: false
  std_rad: 0.001
encoder_noise:
  enabled: false
  std_rad: 2.0e-05
ft_bias:
  enabled: false
  force_std_N: 0.15
  torque_std_Nm: 0.005
ft_drift:
  enabled: false
  force_rate_std_N_per_s: 0.02
  torque_rate_std_Nm_per_s: 0.0005
  poke_duration_s: 2.0
ft_lowpass:
  enabled: false
  time_constant_s: 0.016
  read_after_s: 0.05
ft_quantisation:
  enabled: false
  force_step_N: 0.01
  torque_step_Nm: 0.0005
ft_noise:
  enabled: false
  force_std_N: 0.035
  torque_std_Nm: 0.001
friction:
  enabled: false
  mu_range:
  - 0.3
  - 0.7
mesh:
  enabled: false
  scale_std: 0.003
  surface_offset_range_m:
  - -0.0002
  - 0.0002
offsets:
  enabled: false
  sigma_fraction: 0.5
  y_std_m: 0.0005
  tilt_std_deg: 0.5
stated_sensor:
  enabled: true
  force_std_N: 0.16
  torque_std_Nm: 0.0052
grasp_compliance:
  enabled: true
  stiffness_Nm_per_rad: 30.0
