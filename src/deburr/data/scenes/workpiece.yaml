# Scenario 2 of the paper: an aeronautics-inspired workpiece fixed in front of the robot (a
# skin panel with two ribs forming a narrow channel, a spar wall with two mounting bosses and a
# shelf stiffener), five holes with their own axes, and a plane at the base of the part that the
# arm must not cross (tag: base_plane). Every hole sits on its 10 mm plate (a pad standing proud
# of the surface it is on), so the tip seated in the countersink does not touch the wall behind.
#
# Reach (measured with this tool, tip centre 0.108 m beyond the flange, by bisection on IK with
# the tool axis constrained): the tip centre reaches at most about 0.95 m from the base z axis
# (tool tilted 30 deg down, at 0.25-0.35 m height), so a hole 1.00 m from that axis cannot be
# reached with the tool aligned. The far holes are therefore placed at the edge of the reach:
#   hole2: 0.935 m from the base z axis and 1.000 m from the base origin (0.354 m above it);
#   hole3: 0.920 m from the base z axis (0.946 m from the base origin).
# Both face the robot, tilted 27.5 deg upwards, and need a nearly fully extended arm. hole4 and
# hole5 sit low on the outer faces of the ribs, where the wrist passes within a few centimetres of
# the base plane; hole1 lies at the bottom of the channel between the ribs (0.23 m wide inside:
# the wrist, about 0.19 m across, must dive in between the thin walls).
name: workpiece
start_q: [0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785398]
holes:
  - {name: hole1, center: [0.64, 0.0, 0.09], axis: [0.0, 0.0, 1.0], diameter: 0.004,
     countersink_angle_deg: 120, countersink_diameter: 0.012, plate_size: 0.08}
  - {name: hole2, center: [0.9031, 0.2420, 0.354], axis: [-0.8477, -0.2271, 0.4794], diameter: 0.004,
     countersink_angle_deg: 120, countersink_diameter: 0.012, plate_size: 0.08}
  - {name: hole3, center: [0.8645, -0.3147, 0.22], axis: [-0.8247, 0.3002, 0.4794], diameter: 0.004,
     countersink_angle_deg: 120, countersink_diameter: 0.012, plate_size: 0.08}
  - {name: hole4, center: [0.62, -0.135, 0.15], axis: [0.0, -1.0, 0.0], diameter: 0.004,
     countersink_angle_deg: 120, countersink_diameter: 0.012, plate_size: 0.08}
  - {name: hole5, center: [0.58, 0.135, 0.15], axis: [0.0, 1.0, 0.0], diameter: 0.004,
     countersink_angle_deg: 120, countersink_diameter: 0.012, plate_size: 0.08}
obstacles:
  # the plane at the base of the part: everything below z = 0.04 m is forbidden
  - {type: plane, name: base_plane, tag: base_plane, point: [0.0, 0.0, 0.04], normal: [0.0, 0.0, 1.0]}
  # skin panel (top face z = 0.08 m)
  - {type: box, name: skin, center: [0.72, 0.0, 0.06], size: [0.36, 0.25, 0.04]}
  # ribs: thin walls 0.01 m thick, inner faces at y = +-0.115 m, top at z = 0.28 m
  - {type: box, name: rib_left, center: [0.72, 0.12, 0.18], size: [0.36, 0.01, 0.20]}
  - {type: box, name: rib_right, center: [0.72, -0.12, 0.18], size: [0.36, 0.01, 0.20]}
  # spar wall behind the far holes (front face x = 0.975 m)
  - {type: box, name: spar, center: [0.985, 0.0, 0.30], size: [0.02, 0.90, 0.52]}
  # mounting bosses carrying the far holes' plates (front face 10 mm behind the hole centre)
  - {type: box, name: boss2, center: [0.954, 0.2556, 0.3252], size: [0.10, 0.07, 0.07], rpy: [0.0, 0.5, 0.2618]}
  - {type: box, name: boss3, center: [0.914, -0.3327, 0.1912], size: [0.10, 0.07, 0.07], rpy: [0.0, 0.5, -0.3491]}
  # shelf stiffener between the two far holes (z = 0.295-0.305 m), a thin plate out of the spar
  - {type: box, name: shelf, center: [0.92, 0.0, 0.30], size: [0.11, 0.90, 0.01]}
