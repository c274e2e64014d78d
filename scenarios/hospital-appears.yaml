# Quasi-static: scenario 1, but at t = 8 s a box (a trolley left in the corridor) appears ahead
# of the robot, leaving a 1 m gap along the south wall.
name: hospital-appears
scene: hospital
start: [-4.5, 0.0, 0.0]
goal: [7.5, 0.0]
goal_tolerance: 0.3
timeout_s: 60
wait_s: 2.0
robot: {radius: 0.3, height: 1.2}
camera: {height: 1.1, pitch_deg: 15, width: 128, height_px: 80, rate: 10}
events:
  - {at_s: 8.0, add_box: [[0.0, 0.0, 0.0], [0.6, 1.0, 1.0]]}
