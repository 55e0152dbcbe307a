# Scenario 1 of the paper: one accessible hole on a table in front of the robot,
# at x = 0.52 m, y = 0, at the height of the robot base (z = 0).
# The wall (tag: wall) is placed so that the nominal circular deburring motion would make the
# forearm hit it; `--no-obstacle` removes it.
name: scenario1
table: {height: -0.01, center: [0.55, 0.0], size: [0.8, 1.0], thickness: 0.05}
holes:
  - name: hole1
    center: [0.52, 0.0, 0.0]
    axis: [0.0, 0.0, 1.0]
    diameter: 0.004
    countersink_angle_deg: 120
    countersink_diameter: 0.012
obstacles:
  # A vertical wall on the robot's left (+y side), parallel to the x-z plane. Seated with the tool
  # vertical, the forearm capsule (link5) is 4.6 cm from it; the nominal 7.5 deg pass comes within
  # 0.7 cm (inside the 1 cm margin) and the nominal 15 deg pass would cross it by 2.4 cm.
  - {type: plane, name: wall, tag: wall, point: [0.0, 0.235, 0.0], normal: [0.0, -1.0, 0.0]}
