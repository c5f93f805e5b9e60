# Re-score the embedded docking run from its recorded (ar_track_alvar) detections with a
# few estimator settings: 1 bag x 3 settings. Bags may be globs (e.g. ../archive/*.bag).
kind: replay
bags: [../pool_docking/run.bag]
settings:
  - {estimator: fg, detections: precomputed}
  - {estimator: fg, detections: precomputed, kernel: huber}
  - {estimator: ekf, detections: precomputed}
