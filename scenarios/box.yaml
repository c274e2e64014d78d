# The smallest closed loop: one 0.8 m box on the straight line from start to goal.
name: box
scene: box
start: [0.0, 0.0, 0.0]
goal: [4.5, 0.0]
goal_tolerance: 0.3
timeout_s: 25
wait_s: 2.0
robot: {radius: 0.3, height: 1.2}
camera: {height: 1.1, pitch_deg: 15, width: 96, height_px: 60, rate: 10}
