# Meal Preparation (paper, 5 subtasks): fruit into the bowl, snack boxes into the bin.
# Positions: robot base frame, metres. Sizes: box half extents / ball radius / cylinder radius + half height.
name: meal_prep
title: Meal Preparation
description: Sort the fruit (lemon, two coloured balls) into the fruit bowl and the snack boxes into the snack bin.
objects:
  - {name: lemon, kind: lemon, category: fruit, look: yellow lemon}
  - {name: red_ball, kind: ball, category: fruit, look: red sphere (apple), rgba: [0.85, 0.08, 0.08, 1], size: [0.028]}
  - {name: green_ball, kind: ball, category: fruit, look: green sphere (lime), rgba: [0.15, 0.75, 0.15, 1], size: [0.028]}
  - {name: cereal, kind: cereal, category: snack, look: cereal box}
  - {name: bread, kind: bread, category: snack, look: brown loaf of bread}
receptacles:
  - {name: fruit_bowl, kind: bowl, look: white bowl, rgba: [0.95, 0.95, 0.95, 1], size: [0.18, 0.18, 0.04], anchor: [0.50, 0.30]}
  - {name: snack_bin, kind: bin, look: blue bin, rgba: [0.10, 0.25, 0.80, 1], size: [0.18, 0.18, 0.05], anchor: [0.50, -0.30]}
layout:
  region_x: [0.32, 0.62]
  region_y: [-0.36, 0.36]
  receptacle_jitter: 0.03
  min_gap: 0.05
  reach: 0.68
sequence:
  - {object: lemon, destination: fruit_bowl}
  - {object: red_ball, destination: fruit_bowl}
  - {object: cereal, destination: snack_bin}
  - {object: green_ball, destination: fruit_bowl}
  - {object: bread, destination: snack_bin}
robot_scene: {table_rgba: [0.72, 0.68, 0.62, 1]}
demo_scene: {table_rgba: [0.55, 0.62, 0.66, 1]}
