# Irregular Traversal (paper, 8 subtasks): an arbitrary sequence of moves between plates, hard to say in words.
name: irregular_traversal
title: Irregular Traversal
description: Move the blocks between the plates in the demonstrated, non-logical order.
objects:
  - {name: red_cube, kind: box, category: block, look: red cube, rgba: [0.85, 0.08, 0.08, 1], size: [0.024, 0.024, 0.024]}
  - {name: blue_cube, kind: box, category: block, look: blue cube, rgba: [0.10, 0.30, 0.90, 1], size: [0.024, 0.024, 0.024]}
  - {name: green_cylinder, kind: cylinder, category: block, look: green cylinder, rgba: [0.15, 0.70, 0.15, 1], size: [0.024, 0.03]}
  - {name: orange_cube, kind: box, category: block, look: orange cube, rgba: [0.95, 0.50, 0.05, 1], size: [0.024, 0.024, 0.024]}
receptacles:
  - {name: white_plate, kind: plate, look: white plate, rgba: [0.95, 0.95, 0.95, 1], size: [0.15, 0.15, 0.015], anchor: [0.40, 0.29]}
  - {name: black_plate, kind: plate, look: black plate, rgba: [0.08, 0.08, 0.08, 1], size: [0.15, 0.15, 0.015], anchor: [0.58, 0.20]}
  - {name: cyan_plate, kind: plate, look: cyan plate, rgba: [0.10, 0.80, 0.85, 1], size: [0.15, 0.15, 0.015], anchor: [0.40, -0.29]}
  - {name: pink_plate, kind: plate, look: pink plate, rgba: [0.95, 0.45, 0.75, 1], size: [0.15, 0.15, 0.015], anchor: [0.58, -0.20]}
layout:
  region_x: [0.30, 0.62]
  region_y: [-0.36, 0.36]
  receptacle_jitter: 0.02
  min_gap: 0.05
  reach: 0.68
sequence:
  - {object: red_cube, destination: white_plate}
  - {object: blue_cube, destination: black_plate}
  - {object: red_cube, destination: cyan_plate}
  - {object: green_cylinder, destination: white_plate}
  - {object: orange_cube, destination: pink_plate}
  - {object: blue_cube, destination: white_plate}
  - {object: green_cylinder, destination: black_plate}
  - {object: orange_cube, destination: cyan_plate}
success: {volume_margin_z: 0.08}
robot_scene: {table_rgba: [0.72, 0.68, 0.62, 1]}
demo_scene: {table_rgba: [0.60, 0.66, 0.58, 1]}
