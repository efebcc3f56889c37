# The paper's set-up (Sec. IV-B, Figs. 1 and 7): two Franka Pandas on one table.
#   tool arm:  a Panda Hand holding the wrench; its wrench is Franka's own estimate (franka_ros FrankaState).
#   probe arm: an ATI Gamma F/T sensor on the flange, the probe fixed to it (no gripper), read through netft.
# Topics are franka_ros (ROS 1) names under a namespace per arm; change them to what you record.
# Every pose is {xyz: [m], rpy: [rad]} (URDF roll-pitch-yaw). The numbers marked "measure" are
# placeholders: measure them on your own robot (`multiscope calibrate` fixes the probe arm's base).
format: multiscope.robot_file
version: 1
name: paper_setup
description: Panda + Panda Hand (tool, wrench) and Panda + ATI Gamma (probe, fixed), bases 1.1 m apart
objects:
  tool: {name: wrench}               # a built-in; or {name: my_wrench, mesh: wrench.stl, scale: 0.001}
  probe: {name: probe}
arms:
  tool:
    urdf: panda.urdf                 # the shipped Panda URDF (or your own, relative to this file)
    base_link: panda_link0
    ee_link: panda_hand
    base_pose_W: {xyz: [-0.55, 0.0, 0.0], rpy: [0.0, 0.0, 0.0]}      # defines W
    ee_T_E: {xyz: [0.0, 0.0, 0.1034], rpy: [0.0, 0.0, 0.0]}          # the finger-pad centre (Franka's TCP)
    joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
    finger_joint_names: [panda_finger_joint1, panda_finger_joint2]
    home: [1.696984, -1.701823, -1.212585, -1.955179, -0.184959, 2.021895, -0.360218]
    joints: {topic: /panda_tool/franka_state_controller/franka_states}
    wrench:
      topic: /panda_tool/franka_state_controller/franka_states
      field: K_F_ext_hat_K           # at the stiffness frame K, in K; K = E with the Hand's default end effector
    gripper: {topic: /panda_tool/franka_gripper/joint_states}
  probe:
    urdf: panda.urdf
    base_link: panda_link0
    ee_link: panda_link8             # the flange: no hand on this arm
    base_pose_W: {xyz: [0.55, 0.0, 0.0], rpy: [0.0, 0.0, 3.141592653589793]}   # measure: multiscope calibrate
    # E is the mount's frame: where the probe is fixed on the Gamma's tool plate, y normal to the
    # probe's mid-plane (the plane its pose [x, z, theta] lives in). measure
    ee_T_E: {xyz: [0.0, 0.0, 0.06], rpy: [0.0, 0.0, -0.785398]}
    joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
    home: [0.0, -0.785398, 0.0, -2.356194, 0.0, 1.570796, 0.785398]
    fixed: true                      # a rigid mount, no fingers: the mount's rule replaces the grasp rule
    mount: {face_z: -0.02, radius: 0.0377}   # the Gamma's tool plate, 2 cm behind E (75.4 mm across). measure
    prior: {x: 0.01, z: 0.01, theta_deg: 10}  # what you know of how the probe sits on the mount
    joints: {topic: /panda_probe/franka_state_controller/franka_states}
    wrench:
      topic: /netft_data             # geometry_msgs/WrenchStamped from netft_rdt_driver
      ee_T_sensor: {xyz: [0.0, 0.0, 0.0333], rpy: [0.0, 0.0, 0.0]}   # the Gamma's sensing frame on the flange. measure
      # (or leave ee_T_sensor out and publish panda_link8 -> the message's frame_id on /tf_static)
contacts:                            # the defaults, written out
  threshold_sigmas: 8.0              # a contact: |F - F_rest| > max(min_force, 8 sigma of the noise)
  min_force: 1.0                     # N
  min_duration_s: 0.1
  static_s: 0.2                      # the still, contact-free window before each contact that zeroes it
  settle_s: 0.05                     # left off each end of a contact before averaging
  covariance_floor: {force: 0.05, torque: 0.004}   # N, N·m: what averaging does not remove
calibration:
  arm: probe                         # calibrate moves the probe arm's base; the tool arm defines W
  tool_E_T_probe_E: {xyz: [0.0, 0.06, 0.0], rpy: [1.570796, 0.0, 0.0]}   # how your clamp joins the two E frames. measure
