image_width: 1280
image_height: 720
camera_name: csi_cam_0_optical
camera_matrix:
  rows: 3
  cols: 3
  data: [458.0, 0.0, 639.5, 0.0, 458.0, 359.5, 0.0, 0.0, 1.0]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: [0.02, -0.01, 0.003, -0.0005]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [458.0, 0.0, 639.5, 0.0, 0.0, 458.0, 359.5, 0.0, 0.0, 0.0, 1.0, 0.0]
