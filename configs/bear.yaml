# CAMotics' bear example: a 3-D raster relief, 15,152 feed moves.
# The program is third-party (GPL) and stays in ../shared/gcode (see SOURCES.md there); this job
# needs that folder next to the project.  millsim run configs/bear.yaml
stock:
  box: {min: [0, 0, -20], max: [80, 80, 0]}
tools:
  1: {type: ball, diameter: 3.175, length: 25.4, segments: 32}   # 1/8 in ball nose, 1 in long
toolpath: ../../shared/gcode/bear.nc
machine:
  start: [0, 0, 0]
  arc_tolerance: 0.01
output:
  dir: ../out/bear
  frames_every: 2000
  image_size: [800, 600]
