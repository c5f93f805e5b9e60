# A small docking sweep: 2 estimators x 2 drift ceilings x 2 starts = 8 closed-loop runs
# with the fast camera (about a minute with --jobs 2 on the development machine).
# Starts and drifts are those of `berth dock-mc --seed 7 --starts 2 --max-drift D`.
# Seed 7 is a development seed (< 1000): fine for trying the tool, not for figures.
kind: docking
seed: 7
starts: 2
drifts_mps: [0.0, 0.05]
estimators: [truth, ekf]
duration_s: 60
