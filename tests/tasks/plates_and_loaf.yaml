# A task file beyond the paper's three (not bundled; tests/tasks/): flat destinations, one of them in the middle of
# the table, a loaf, a look-alike pair of red blocks, a block moved twice, and a last step that matters.
# Positions: robot base frame, metres. Sizes: box half extents / ball radius / cylinder radius + half height.
name: plates_and_loaf
title: Plates and a Loaf
description: Set the loaf on the green plate in the middle, sort the blocks between the spot and the plate, bin the can.
objects:
  - {name: bread, kind: bread, category: food, look: brown loaf of bread}
  - {name: can, kind: can, category: trash, look: red soda can}
  - {name: red_block, kind: box, category: block, look: red cube, rgba: [0.85, 0.10, 0.10, 1], size: [0.022, 0.022, 0.022]}
  - {name: scarlet_block, kind: box, category: block, look: red cube (a shade more orange), rgba: [0.90, 0.22, 0.10, 1], size: [0.022, 0.022, 0.022]}
  - {name: yellow_ball, kind: ball, category: toy, look: yellow sphere, rgba: [0.95, 0.85, 0.10, 1], size: [0.026]}
receptacles:
  - {name: green_plate, kind: plate, look: green plate, rgba: [0.20, 0.65, 0.30, 1], size: [0.17, 0.17, 0.015], anchor: [0.47, 0.00]}
  - {name: white_spot, kind: spot, look: white square spot, rgba: [0.95, 0.95, 0.95, 1], size: [0.13, 0.13, 0.004], anchor: [0.38, 0.27]}
  - {name: grey_bin, kind: bin, look: grey bin, rgba: [0.45, 0.45, 0.48, 1], size: [0.17, 0.17, 0.05], anchor: [0.52, -0.29]}
layout:
  region_x: [0.30, 0.62]
  region_y: [-0.36, 0.36]
  receptacle_jitter: 0.02
  min_gap: 0.05
  reach: 0.68
sequence:
  - {object: bread, destination: green_plate}
  - {object: red_block, destination: white_spot}
  - {object: can, destination: grey_bin}
  - {object: red_block, destination: green_plate}
  - {object: scarlet_block, destination: white_spot}
  - {object: yellow_ball, destination: grey_bin}
success: {volume_margin_z: 0.08}
robot_scene: {table_rgba: [0.72, 0.68, 0.62, 1]}
demo_scene: {table_rgba: [0.58, 0.60, 0.66, 1]}
