# Sidecar of arm3.urdf: the test arm of a user's own robot (tests/bundles, tests/api, tests/offline).
id: user_arm3
name: user test arm (3 joints)
source: hand-made test fixture (arm3.urdf)
convention: urdf
urdf: arm3.urdf
urdf_joints: [yaw, shoulder, elbow]
flange_parent: tip
sensing:
  mode: joint_torque
  torque_sensors: {range: [60, 80, 40], resolution: [0.001, 0.001, 0.001], relative_error: [0.02, 0.02, 0.02]}
reach: {shoulder_joint: 2, wrist_joint: 3}
payload: {max_mass: 2.0}
