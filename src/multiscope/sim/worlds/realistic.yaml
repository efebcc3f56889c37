# A realistic world: two calibrated Franka Pandas whose wrists report Franka's own external-wrench estimate,
# holding printed or machined objects. Every magnitude says where it comes from; "assumed" says why.
# A grasp's slip (beyond the pads' friction) is not simulated: the pokes' moments stay below it (grasp_compliance).
# stated_sensor is not a mismatch: it is what the simulated robot states of its own sensors.
format: multiscope.world
version: 1
name: realistic
description: calibrated Pandas, Franka's wrench estimate, real objects; each magnitude's source in a comment

base_residual:
  enabled: true
  # The paper's arm-to-arm calibration left 3-7 mm RMS between the two arms' point clouds
  # (paper/results.json: calibration.rms_after_mm). That RMS includes the arms' own kinematic error, so it
  # bounds the base's residual from above: we take its lower end.
  translation_rms_m: 0.003
  # Assumed: the rotation that moves a point 0.3 m from the base (the poking workspace) by ~1 mm, the same
  # order as the translation left; the paper reports no rotation.
  rotation_rms_deg: 0.2

joint_offsets:
  enabled: true
  # Assumed, bounded by two measurements: an uncalibrated Panda's model errs by ~10 mm at the flange,
  # calibrated 0.2 mm (Franzese, Spahn et al., MUKCa, arXiv 2503.12584); 1 mrad a joint over the Panda's
  # ~0.6 m chain gives ~1-2 mm, inside the paper's 3-7 mm residual after base calibration.
  std_rad: 0.001

encoder_noise:
  enabled: true
  # Assumed: one count of an 18-bit absolute joint encoder (2 pi / 2^18 = 2.4e-5 rad); Franka publishes
  # no joint-position noise, only +-0.1 mm pose repeatability (Franka Emika Panda datasheet).
  std_rad: 2.0e-5

ft_bias:
  enabled: true
  # Franka Emika Panda datasheet (as quoted in public notes on its force sensing): force repeatability 0.15 N,
  # relative force accuracy 0.8 N. Zeroing before each contact removes the static part; what stays is of the
  # order of the repeatability. The issue's measured 0.14 N constant bias is of this size.
  force_std_N: 0.15
  # Assumed: 0.15 N at a ~3 cm lever (the grasp point to the wrist's E), as in the issue's 0.005 N·m.
  torque_std_Nm: 0.005

ft_drift:
  enabled: true
  # Assumed: the datasheets quote no drift rate for the joint-torque estimate; 0.02 N/s over a 2 s poke
  # is 0.04 N, a quarter of the bias above (a strain-gauge F/T's thermal drift is of this order per minute).
  force_rate_std_N_per_s: 0.02
  torque_rate_std_Nm_per_s: 0.0005
  # Assumed: approach, 3 N push and hold of one guarded move.
  poke_duration_s: 2.0

ft_lowpass:
  enabled: true
  # Franka's datasheet quotes a force bandwidth of 10 Hz at -3 dB: a first-order time constant of
  # 1 / (2 pi 10 Hz) = 0.016 s.
  time_constant_s: 0.016
  # Assumed: a guarded move stops on a force threshold and reads ~3 time constants later (95 % of the step).
  read_after_s: 0.05

ft_quantisation:
  enabled: true
  # Assumed: Franka publishes a force resolution below 0.05 N; an ATI Nano17/Mini40's resolution is
  # 1/320 - 1/100 N. We take 0.01 N and 0.0005 N·m, between the two.
  force_step_N: 0.01
  torque_step_Nm: 0.0005

ft_noise:
  enabled: true
  # Franka Emika Panda datasheet (as quoted in public notes): force noise 0.035 N RMS.
  force_std_N: 0.035
  # Assumed: 0.035 N at a ~3 cm lever.
  torque_std_Nm: 0.001

friction:
  enabled: true
  # Assumed: handbook dry static coefficients of the pairs in play (steel on steel ~0.5-0.8, aluminium on
  # steel ~0.5-0.6, PLA on PLA or steel ~0.3-0.5); the estimator keeps its 0.5.
  mu_range: [0.3, 0.7]

mesh:
  enabled: true
  # Assumed: an FDM print's dimensional tolerance, commonly quoted as +-0.2 mm or ~0.5 %; a scale error of
  # 0.3 % (1 sigma) and a uniform surface offset within +-0.2 mm.
  scale_std: 0.003
  surface_offset_range_m: [-0.0002, 0.0002]

offsets:
  enabled: true
  # Assumed: a person or a pick places the object near the nominal grasp more often than at the prior's edge:
  # Gaussian, sigma half the prior's half-width, clipped to the prior (not the estimator's uniform prior).
  sigma_fraction: 0.5
  # Assumed: the Panda hand centres the object between coupled fingers to ~0.5 mm, and flat pads on a flat
  # object leave a tilt out of the x-z plane of ~0.5 deg.
  y_std_m: 0.0005
  tilt_std_deg: 0.5

stated_sensor:
  enabled: true
  # What the robot itself states of its wrists, as each poke's Sigma_m (not a mismatch: a robot knows its
  # datasheet, not its drawn errors): the Panda's force repeatability 0.15 N, its noise 0.035 N and a poke's
  # drift 0.04 N in quadrature (0.16 N); the torque's 0.005, 0.001 and 0.001 N·m likewise (0.0052 N·m).
  force_std_N: 0.16
  torque_std_Nm: 0.0052

grasp_compliance:
  enabled: true
  # Assumed: the Franka Hand's datasheet gives no torsional stiffness of a grasp. 30 N·m/rad turns an object
  # 0.6 deg under a 3 N poke 10 cm from the pads (0.3 N·m). The pads' friction limit, 2 x (2/3) mu F r =
  # 2 x (2/3) x 0.5 x 70 N x 9 mm = 0.4 N·m (70 N continuous grip force: Franka Hand datasheet; pads 18 mm
  # wide), is above the pokes' moments, so the grasp gives without slipping.
  stiffness_Nm_per_rad: 30.0
