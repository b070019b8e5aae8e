# The real tendon (wire)-driven continuum robot (Bigyuun/LSTM-force-estimation @ 621b92c9): 16 trials, one
# low-pass-filtered CSV each (header; the `image` column is text and not read). The camera's 8 segment angles
# are in a JSON file beside each CSV, matched to the rows by the stamp in the image name
# (service.datasets.continuum_tdcr). Units are raw (PROVENANCE.md): wire length mm (presumably), load cells and
# F/T in the sensors' own units, so they are x_ or tendon columns with the unit declared as it is.
# The list is explicit: a missing trial is reported by name, an extra file is not read.
# ${DATA} is the shared data directory (service.datasets.data_dir()).
description: real TDCR, Bigyuun/LSTM-force-estimation @ 621b92c9 (raw units)
sources:
  trial: {format: csv, header: true}
time:
  columns: {sec: s, nanosec: ns}   # ROS stamp split in two columns
columns:
  tendon_pos_1: {from: "wire length #0", unit: mm}
  tendon_pos_2: {from: "wire length #1", unit: mm}
  tendon_tension_1: {from: "loadcell #0", unit: raw}
  tendon_tension_2: {from: "loadcell #1", unit: raw}
  x_motor_1: {from: "motor position #0", unit: counts}
  x_motor_2: {from: "motor position #1", unit: counts}
  x_ft_fx: {from: fx, unit: raw}
  x_ft_fy: {from: fy, unit: raw}
  x_ft_fz: {from: fz, unit: raw}
  x_ft_tx: {from: tx, unit: raw}
  x_ft_ty: {from: ty, unit: raw}
  x_ft_tz: {from: tz, unit: raw}
  x_sec: {from: sec, unit: s}
  x_nanosec: {from: nanosec, unit: ns}
episodes:
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-43-56 no-payload.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-47-10 45 un-tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-48-17 90 un-tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-49-24 135 un-tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-51-47 180 un-tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-53-15 0 un-tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-55-27 0 tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-57-10 45 tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-58-28 90 tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-10-59-28 135 tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-11-00-31 180 tight.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-11-01-42 45 y-dynamic.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-11-04-34 135 y-dynamic.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-11-13-13 70 y-dynamic.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-10-11-19-17 160 y-dynamics.csv"}
  - {trial: "${DATA}/continuum_tdcr/data_LPF_2024-10-11-10-56-25 sine-dynamic.csv"}
