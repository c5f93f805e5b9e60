# A small gain search: 4 development starts (seed 7, no drift and 5 cm/s) x 12 trials of
# the dock controller, plus the two baselines (thesis path-following K = 0.5, 20, 5, and
# the dock defaults), with the true state (about 3 min with --jobs 2 here).
# Seed 7 is a development seed (< 1000): tune here, score the result on seeds >= 1000.
kind: tune
seed: 7
starts: 2
drifts_mps: [0.0, 0.05]
estimator: truth
duration_s: 60
trials: 12
batch: 4
sampler_seed: 0
space:
  cruise_speed_mps: [0.08, 0.25]
  heading_wn_radps: [1.0, 4.0]
  lookahead_m: [0.15, 0.6]
  arrival_speed_mps: [0.02, 0.08]
