# Rethink Baxter left arm (EduardoRosLab/Baxter_Dynamic_Model @ 4b89e93b): 12 trajectories, one file each,
# space-separated with a header; ~100 Hz with no time column, so t = row / 100 Hz. rad, rad/s, N·m.
# The list is explicit: a file dropped into the folder is not trained on, a missing one is refused by name.
# ${DATA} is the shared data directory (service.datasets.data_dir()).
description: Baxter left arm, EduardoRosLab/Baxter_Dynamic_Model @ 4b89e93b
sources:
  trajectory: {format: whitespace, header: true}
time: {rate_hz: 100.0}
columns:
  q_1: ang_left_s0
  q_2: ang_left_s1
  q_3: ang_left_e0
  q_4: ang_left_e1
  q_5: ang_left_w0
  q_6: ang_left_w1
  q_7: ang_left_w2
  qd_1: vel_left_s0
  qd_2: vel_left_s1
  qd_3: vel_left_e0
  qd_4: vel_left_e1
  qd_5: vel_left_w0
  qd_6: vel_left_w1
  qd_7: vel_left_w2
  tau_1: torq_left_s0
  tau_2: torq_left_s1
  tau_3: torq_left_e0
  tau_4: torq_left_e1
  tau_5: torq_left_w0
  tau_6: torq_left_w1
  tau_7: torq_left_w2
episodes:
  - {trajectory: "${DATA}/baxter/Random_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_10s_T2_5_Tz_4T_r15_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_10s_T2_5_Tz_4T_r18_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_10s_T2_Tz_5T_r10_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_10s_T2_Tz_5T_r5_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_12_5s_T2_5_Tz_5T_r15_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_12s_T2_Tz_6T_r10_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_12s_T2_Tz_6T_r5_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_15s_T2_5_Tz_6T_r15_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_15s_T2_5_Tz_6T_r18_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_8s_T2_Tz_4T_r10_ang_vel_torq.csv"}
  - {trajectory: "${DATA}/baxter/sin_XYZ_8s_T2_Tz_4T_r5_ang_vel_torq.csv"}
