# berth default world: the thesis's 2.5 x 5 m pool with the dock centred on one long wall.
# map: origin at the dock mouth on the waterline, +x out of the dock into the pool, z up.
# tags: T_map_tag per tag (tag z out of the tag toward the viewer, x right, y up); size = black square side, m.
pool:
  x_range: [-0.5, 2.0]
  y_range: [-2.5, 2.5]
  wall_height: 0.4
  inflation: 0.3
dock: {back_x: -0.5, half_width: 0.2, finger_length: 0.5, finger_thickness: 0.05,
  height: 0.25, face_half_width: 0.6}
virtual_obstacles:
- centre: [0.0, 0.6]
  radius: 0.35
- centre: [0.0, -0.6]
  radius: 0.35
origin: {latitude: 48.4634, longitude: -123.3117, altitude: 20.0, map_x_bearing: 90.0}
tag_family: tag36h11
tags:
- id: 0
  size: 0.08
  position: [-0.499, 0.0, 0.125]
  orientation: [0.5, 0.5, 0.5, 0.5]
- id: 1
  size: 0.12
  position: [0.001, 0.42, 0.13]
  orientation: [0.5, 0.5, 0.5, 0.5]
- id: 2
  size: 0.12
  position: [0.001, -0.42, 0.13]
  orientation: [0.5, 0.5, 0.5, 0.5]
- id: 3
  size: 0.08
  position: [-0.25, 0.199, 0.125]
  orientation: [0.707106781, -0.0, 0.0, 0.707106781]
- id: 4
  size: 0.08
  position: [-0.25, -0.199, 0.125]
  orientation: [0.0, 0.707106781, 0.707106781, 0.0]
- id: 5
  size: 0.15
  position: [-0.499, 1.2, 0.2]
  orientation: [0.5, 0.5, 0.5, 0.5]
- id: 6
  size: 0.15
  position: [-0.499, -1.2, 0.2]
  orientation: [0.5, 0.5, 0.5, 0.5]
- id: 7
  size: 0.15
  position: [-0.499, 2.05, 0.2]
  orientation: [0.5, 0.5, 0.5, 0.5]
- id: 8
  size: 0.15
  position: [-0.499, -2.05, 0.2]
  orientation: [0.5, 0.5, 0.5, 0.5]
- id: 9
  size: 0.15
  position: [0.5, 2.499, 0.2]
  orientation: [0.707106781, -0.0, 0.0, 0.707106781]
- id: 10
  size: 0.15
  position: [1.45, 2.499, 0.2]
  orientation: [0.707106781, -0.0, 0.0, 0.707106781]
- id: 11
  size: 0.15
  position: [0.5, -2.499, 0.2]
  orientation: [0.0, 0.707106781, 0.707106781, 0.0]
- id: 12
  size: 0.15
  position: [1.45, -2.499, 0.2]
  orientation: [0.0, 0.707106781, 0.707106781, 0.0]
- id: 13
  size: 0.15
  position: [1.999, 1.0, 0.2]
  orientation: [0.5, -0.5, -0.5, 0.5]
- id: 14
  size: 0.15
  position: [1.999, -1.0, 0.2]
  orientation: [0.5, -0.5, -0.5, 0.5]
