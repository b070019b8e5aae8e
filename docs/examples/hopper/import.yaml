# Column map: the 2-DoF hopper leg on its vertical test stand (mim_estimation, `dg_hopper_teststand-*.dat`)
# -> a recording. One file per signal, whitespace-separated, no header; the first column of every file is the
# controller's tick counter (1 kHz), the same in all files, so the files are joined on it. The files end a few
# ticks apart (2,991 to 2,996 rows): the inner join keeps the 2,991 ticks all of them have.
#
#   wrench import table docs/examples/hopper/import.yaml --data-dir DIR --robot teststand.urdf --out hop.parquet
#
# DIR is the folder holding the .dat files; teststand.urdf (robot_properties_teststand) needs its sidecar
# teststand.yaml beside it: `wrench robot init teststand.urdf --flange contact --joints HFE,KFE --lock joint_z=0`
# (urdf_joints [HFE, KFE], urdf_lock {joint_z: 0}, flange_parent contact: the flange is the foot point).
description: >-
  hopper test stand (machines-in-motion/mim_estimation @ 7f1b68f2, config/demos_and_tests/hopper_data);
  joint torques from the motor drivers, foot force from an ATI sensor under the foot
sources:
  position: {path: "${DATA}/dg_hopper_teststand-joint_positions.dat", format: whitespace, header: false,
             names: [tick, HFE, KFE]}     # rad
  velocity: {path: "${DATA}/dg_hopper_teststand-joint_velocities.dat", format: whitespace, header: false,
             names: [tick, HFE, KFE]}     # rad/s
  torque: {path: "${DATA}/dg_hopper_teststand-joint_torques.dat", format: whitespace, header: false,
           names: [tick, HFE, KFE]}       # N·m
  ati_force: {path: "${DATA}/dg_hopper_teststand-ati_force.dat", format: whitespace, header: false,
              names: [tick, fx, fy, fz]}  # N
  ati_torque: {path: "${DATA}/dg_hopper_teststand-ati_torque.dat", format: whitespace, header: false,
               names: [tick, mx, my, mz]}  # N·m, about the sensor's own origin
  contact: {path: "${DATA}/dg_hopper_teststand-contact_sensors.dat", format: whitespace, header: false,
            names: [tick, value]}
  sliders: {path: "${DATA}/dg_hopper_teststand-slider_positions.dat", format: whitespace, header: false,
            names: [tick, a, b]}
join: {key: tick}
time: {tick: position.tick, rate_hz: 1000.0}
columns:
  q_1: position.HFE
  q_2: position.KFE
  qd_1: velocity.HFE
  qd_2: velocity.KFE
  tau_1: torque.HFE
  tau_2: torque.KFE
  # The contact sensor under the foot reads about 0.03-0.3 while the ATI force is several newtons and about 0.9
  # while it is below 2 N: a raw, dimensionless signal, kept as it is.
  x_contact: contact.value
  # slider_positions are the two analog sliders of the control board (operator inputs, 0..1): they stay within
  # 0.17-0.19 and 0.02-0.04 through the whole log while the leg moves the hip 0.14 m up and down. They are not the
  # stand's rail (joint_z), whose height the upstream log keeps in height_sensors.dat, a file not in this copy;
  # so there is no x_slider_z here, and the model locks joint_z (a vertical translation: it does not turn any
  # axis, so the world-to-flange rotation below does not depend on it).
  x_slider_1: sliders.a
  x_slider_2: sliders.b
  # The ATI moments are about the sensor's origin, not about the foot, and where the foot stands on the sensor
  # is not recorded: kept for reference only.
  x_ati_mx: {from: ati_torque.mx, unit: "N·m"}
  x_ati_my: {from: ati_torque.my, unit: "N·m"}
  x_ati_mz: {from: ati_torque.mz, unit: "N·m"}
wrench:
  # The sensor is fixed to the ground: its axes are world axes (z up). Sign, from the data: while the foot stands
  # (contact sensor low, knee torque 0.3-2.7 N·m) fz is +3 to +17 N, and about 0 in flight (contact sensor
  # high): the ground pushes the foot up, +z in world, so fz as logged is the force ON the robot (on_robot).
  # The joint torques agree: in stance the measured tau follows tau = g(q) - J^T F with F as logged (correlation
  # 0.97 at the knee, 0.68 at the hip); with fz negated the knee's correlation is -0.93.
  # With the foot a point contact at the flange (`contact`), the moment there is zero.
  frame: world
  sign: on_robot
  force: [ati_force.fx, ati_force.fy, ati_force.fz]
  moment: point_contact
