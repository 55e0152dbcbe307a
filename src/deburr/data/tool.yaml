# The deburring tool on the Panda flange (panda_link8), described once.
# Frames: z along the tool axis, pointing away from the flange.
# Units: m, kg. Inertias are computed from the primitive shapes.
mount:            # upper half of the force-torque sensor (rigid with the flange)
  radius: 0.0225      # [m] ATI Mini45-like: 45 mm diameter
  length: 0.008       # [m] half of the 16 mm sensor height
  mass: 0.045         # [kg]
sensor:           # measurement plane sits between mount and tool body
  offset: 0.008       # [m] flange -> measurement frame along z (interface of the two sensor halves)
tool:             # everything below the measurement plane
  body_radius: 0.0225 # [m] lower half of the sensor
  body_length: 0.008  # [m]
  body_mass: 0.045    # [kg]
  shaft_radius: 0.006 # [m]
  shaft_length: 0.10  # [m] from the measurement plane to the tip centre
  shaft_mass: 0.06    # [kg]
  tip_radius: 0.005   # [m] spherical tip
  tip_mass: 0.004     # [kg]
