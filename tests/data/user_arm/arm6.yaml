# Sidecar of arm6.urdf: a 6-joint test arm of a user's own robot (tests/api/test_user_robot.py).
id: user_arm6
name: user test arm (6 joints)
source: hand-made test fixture (arm6.urdf)
convention: urdf
urdf: arm6.urdf
flange_parent: flange_link
tool: {xyz: [0.0, 0.0, 0.1]}
sensing:
  mode: joint_torque
  torque_sensors: {range: [100, 120, 60, 20, 20, 10], resolution: [0.001, 0.001, 0.001, 0.001, 0.001, 0.001],
                   relative_error: [0.02, 0.02, 0.02, 0.02, 0.02, 0.02]}
reach: {shoulder_joint: 2, wrist_joint: 5}
payload: {max_mass: 3.0}
