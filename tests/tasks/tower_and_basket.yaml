# A task file beyond the paper's three (not bundled; tests/tasks/): four steps, a tower built and taken apart (a cube
# stacked on a block, then moved off it again into a basket), a basket that takes two things, and a spot on the
# table's far side.
# Positions: robot base frame, metres. Sizes: box half extents / ball radius / cylinder radius + half height.
name: tower_and_basket
title: Tower and Basket
description: Set the green block on the pink spot and the red cube on it, basket the can, then basket the red cube too.
objects:
  - {name: green_block, kind: box, category: block, look: green block, rgba: [0.15, 0.65, 0.25, 1], size: [0.028, 0.028, 0.022]}
  - {name: red_cube, kind: box, category: block, look: red cube, rgba: [0.85, 0.10, 0.10, 1], size: [0.02, 0.02, 0.02]}
  - {name: can, kind: can, category: trash, look: red soda can}
  - {name: blue_ball, kind: ball, category: toy, look: blue sphere, rgba: [0.15, 0.35, 0.90, 1], size: [0.025]}
receptacles:
  - {name: pink_spot, kind: spot, look: pink square spot, rgba: [0.95, 0.45, 0.70, 1], size: [0.14, 0.14, 0.004], anchor: [0.56, 0.22]}
  - {name: blue_basket, kind: basket, look: blue basket, rgba: [0.20, 0.35, 0.75, 1], size: [0.18, 0.18, 0.06], anchor: [0.42, -0.27]}
layout:
  region_x: [0.30, 0.62]
  region_y: [-0.36, 0.36]
  receptacle_jitter: 0.02
  min_gap: 0.05
  reach: 0.68
sequence:
  - {object: green_block, destination: pink_spot}
  - {object: red_cube, destination: green_block}
  - {object: can, destination: blue_basket}
  - {object: red_cube, destination: blue_basket}
success: {volume_margin_z: 0.08}
robot_scene: {table_rgba: [0.72, 0.68, 0.62, 1]}
demo_scene: {table_rgba: [0.64, 0.62, 0.58, 1]}
