# robotctl mission docs/missions/corridor-and-back.yaml
#
# Corridor frame: x along the corridor, y to the LEFT of the centreline, headings counter-clockwise
# from +x. Lengths in metres, durations in seconds, headings in degrees (robotctl sends radians).
# Each step is a map with `task` and its fields, or the name alone for a task without fields.
mission:
  - task: follow          # hold the centreline (y = 0) up to x = 8 m, then stop
    lateral_m: 0.0
    to_x_m: 8.0
  - turn_around           # face back down the corridor (yaw 180 deg)
  - task: follow          # return on the line 0.4 m left of the centreline, stop at x = 1 m
    lateral_m: 0.4
    to_x_m: 1.0
  - turn_around
# The other tasks:
#   - {task: go_to, x_m: 2.0, y_m: -0.3, yaw_deg: 0}    yaw_deg optional: keep the arrival heading
#   - {task: turn_to, yaw_deg: 90}
#   - {task: wait, duration_s: 2.5}
#   - {task: follow, lateral_m: 0.2, to_x_m: 5.0, speed_mps: 0.3}   speed_mps optional
