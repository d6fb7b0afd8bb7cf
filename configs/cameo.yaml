# CAMotics' cameo example: a 3-D raster relief over a 167 x 208 mm plate, 35,279 feed moves (the
# largest real program here: a stress job for the final check's spatial index).
# The program is third-party (GPL) and stays in ../shared/gcode (see SOURCES.md there); this job
# needs that folder next to the project.  millsim run configs/cameo.yaml
stock:
  box: {min: [-83.6, -104.153, -7], max: [83.6, 103.747, 0]}
tools:
  1: {type: ball, diameter: 2, length: 10, segments: 32}   # 2 mm ball nose, 10 mm long
toolpath: ../../shared/gcode/cameo.nc
machine:
  start: [0, 0, 0]
  arc_tolerance: 0.01
output:
  dir: ../out/cameo
  frames_every: 10000
  image_size: [800, 600]
