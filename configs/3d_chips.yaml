# LinuxCNC's 3D_Chips example: a 3-D ball-nose surface, 4,681 feed moves.
# The program is third-party (GPL) and stays in ../shared/gcode (see SOURCES.md there); this job
# needs that folder next to the project.  millsim run configs/3d_chips.yaml
stock:
  box: {min: [-50, -50, -50], max: [50, 50, 0]}   # 100 x 100 x 50 block, zero at the centre of the top
tools:
  1: {type: ball, diameter: 10, length: 50, segments: 32}
toolpath: ../../shared/gcode/3D_Chips.ngc
machine:
  start: [0, 0, 0]
  arc_tolerance: 0.01
output:
  dir: ../out/3d_chips
  frames_every: 500
  image_size: [800, 600]
