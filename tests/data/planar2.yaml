# A planar 2-joint arm (both axes along z, standard DH), round numbers: a force along z or a moment about x/y
# never shows in its joint torques. Not a real robot.
id: planar2
name: test arm RR planar
source: hand-made test fixture
convention: standard
joints:
  - {name: shoulder, a: 0.4, lower: -3.0, upper: 3.0, velocity: 2.0, effort: 50.0,
     link: {mass: 1.0, com: [-0.2, 0.0, 0.0], inertia: [0.001, 0.01, 0.01, 0, 0, 0]}}
  - {name: elbow, a: 0.3, lower: -2.5, upper: 2.5, velocity: 2.0, effort: 30.0,
     link: {mass: 0.5, com: [-0.15, 0.0, 0.0], inertia: [0.001, 0.005, 0.005, 0, 0, 0]}}
tool: {xyz: [0.05, 0.0, 0.0]}
sensing:
  mode: joint_torque
  torque_sensors: {range: [50, 30], resolution: [0.001, 0.001], relative_error: [0.02, 0.02]}
reach: {shoulder_joint: 1, wrist_joint: 2}
