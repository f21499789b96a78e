# Tidy Up the Desk (paper, 5 subtasks): trash into the bin, useful items into the basket.
name: tidy_up
title: Tidy Up the Desk
description: Throw the trash (can, bottle, milk carton) into the bin and put the useful items into the basket.
objects:
  - {name: can, kind: can, category: trash, look: red soda can}
  - {name: bottle, kind: bottle, category: trash, look: green glass bottle}
  - {name: milk, kind: milk, category: trash, look: white milk carton}
  - {name: eraser, kind: box, category: useful, look: blue block (eraser), rgba: [0.10, 0.35, 0.90, 1], size: [0.025, 0.035, 0.02]}
  - {name: marker, kind: cylinder, category: useful, look: purple cylinder (marker cup), rgba: [0.55, 0.15, 0.70, 1], size: [0.024, 0.04]}
receptacles:
  - {name: trash_bin, kind: bin, look: dark grey bin, rgba: [0.22, 0.22, 0.24, 1], size: [0.20, 0.20, 0.05], anchor: [0.50, -0.30]}
  - {name: basket, kind: basket, look: orange basket, rgba: [0.95, 0.55, 0.10, 1], size: [0.18, 0.18, 0.05], anchor: [0.50, 0.30]}
layout:
  region_x: [0.32, 0.62]
  region_y: [-0.36, 0.36]
  receptacle_jitter: 0.03
  min_gap: 0.05
  reach: 0.68
sequence:
  - {object: can, destination: trash_bin}
  - {object: eraser, destination: basket}
  - {object: bottle, destination: trash_bin}
  - {object: marker, destination: basket}
  - {object: milk, destination: trash_bin}
robot_scene: {table_rgba: [0.72, 0.68, 0.62, 1]}
demo_scene: {table_rgba: [0.62, 0.58, 0.50, 1]}
