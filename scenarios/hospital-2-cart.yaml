# Hospital scenario 2: from the corridor to the ward's north side; a cart stands on the straight line.
name: hospital-2-cart
scene: hospital
start: [-3.0, 0.3, 0.0]
goal: [6.0, 1.4]
goal_tolerance: 0.3
timeout_s: 60
wait_s: 2.0
robot: {radius: 0.3, height: 1.2}
camera: {height: 1.1, pitch_deg: 15, width: 128, height_px: 80, rate: 10}
