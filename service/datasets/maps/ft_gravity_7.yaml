# Tool gravity on an ATI Axia80 F/T sensor (leledeyuan00/Gravity-Compensation-F-T-sensor @ 139efe18), 7 static
# poses: two headerless comma-separated files, row k of one belongs to row k of the other. Pose: position of
# the sensor link in the robot base frame (m) and its orientation as a quaternion (x, y, z, w); wrench: force (N)
# and moment (N·m) already rotated into the base frame, moments about the sensor origin.
# ${DATA} is the shared data directory (service.datasets.data_dir()).
description: ft_gravity_calib (7 poses), leledeyuan00/Gravity-Compensation-F-T-sensor @ 139efe18
sources:
  pose: {path: "${DATA}/ft_gravity_calib/recorded_messages_pose.txt", format: csv, header: false,
         names: [x, y, z, qx, qy, qz, qw]}
  wrench: {path: "${DATA}/ft_gravity_calib/recorded_messages_wrench.txt", format: csv, header: false,
           names: [fx, fy, fz, tx, ty, tz]}
join: {key: row}
columns:
  x_position_x: {from: pose.x, unit: m}
  x_position_y: {from: pose.y, unit: m}
  x_position_z: {from: pose.z, unit: m}
  x_quat_x: pose.qx
  x_quat_y: pose.qy
  x_quat_z: pose.qz
  x_quat_w: pose.qw
  x_force_base_x: {from: wrench.fx, unit: N}
  x_force_base_y: {from: wrench.fy, unit: N}
  x_force_base_z: {from: wrench.fz, unit: N}
  x_moment_base_x: {from: wrench.tx, unit: "N·m"}
  x_moment_base_y: {from: wrench.ty, unit: "N·m"}
  x_moment_base_z: {from: wrench.tz, unit: "N·m"}
