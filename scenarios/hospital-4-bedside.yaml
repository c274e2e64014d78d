# Hospital scenario 4: across the ward to a bedside, between two beds, past a cart.
name: hospital-4-bedside
scene: hospital
start: [3.0, -1.5, 90.0]
goal: [6.5, 2.9]
goal_tolerance: 0.3
timeout_s: 60
wait_s: 2.0
robot: {radius: 0.3, height: 1.2}
camera: {height: 1.1, pitch_deg: 15, width: 128, height_px: 80, rate: 10}
