# A task file beyond the paper's three (not bundled; tests/tasks/): a stacking step (the destination is another
# object, set down on a spot in the middle of the table first), flat destinations, a look-alike pair of purple
# cylinders that rest side by side on one plate before one of them moves again, and 7 steps.
# Positions: robot base frame, metres. Sizes: box half extents / ball radius / cylinder radius + half height.
name: stack_and_sort
title: Stack and Sort
description: Set the big blue block on the black spot and stack the small yellow cube on it; sort the rest between the plate and the bowl.
objects:
  - {name: blue_base, kind: box, category: block, look: big blue block, rgba: [0.12, 0.30, 0.85, 1], size: [0.035, 0.035, 0.025]}
  - {name: yellow_cube, kind: box, category: block, look: small yellow cube, rgba: [0.95, 0.80, 0.10, 1], size: [0.02, 0.02, 0.02]}
  - {name: purple_cup, kind: cylinder, category: cup, look: purple cylinder, rgba: [0.55, 0.15, 0.70, 1], size: [0.024, 0.035]}
  - {name: violet_cup, kind: cylinder, category: cup, look: purple cylinder (a shade bluer), rgba: [0.48, 0.18, 0.78, 1], size: [0.024, 0.035]}
  - {name: lemon, kind: lemon, category: fruit, look: yellow lemon}
  - {name: milk, kind: milk, category: drink, look: white milk carton}
receptacles:
  - {name: orange_plate, kind: plate, look: orange plate, rgba: [0.95, 0.55, 0.15, 1], size: [0.15, 0.15, 0.015], anchor: [0.40, 0.26]}
  - {name: black_spot, kind: spot, look: black square spot, rgba: [0.08, 0.08, 0.08, 1], size: [0.14, 0.14, 0.004], anchor: [0.50, 0.02]}
  - {name: white_bowl, kind: bowl, look: white bowl, rgba: [0.95, 0.95, 0.95, 1], size: [0.17, 0.17, 0.04], anchor: [0.50, -0.29]}
layout:
  region_x: [0.30, 0.62]
  region_y: [-0.36, 0.36]
  receptacle_jitter: 0.02
  min_gap: 0.05
  reach: 0.68
sequence:
  - {object: purple_cup, destination: orange_plate}
  - {object: blue_base, destination: black_spot}
  - {object: lemon, destination: white_bowl}
  - {object: yellow_cube, destination: blue_base}
  - {object: violet_cup, destination: orange_plate}
  - {object: purple_cup, destination: white_bowl}
  - {object: milk, destination: orange_plate}
success: {volume_margin_z: 0.08}
robot_scene: {table_rgba: [0.72, 0.68, 0.62, 1]}
demo_scene: {table_rgba: [0.62, 0.64, 0.56, 1]}
