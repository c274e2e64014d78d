# Hospital scenario 1: down the corridor into the ward, past the column, to the far side.
name: hospital-1-column
scene: hospital
start: [-4.5, 0.0, 0.0]     # x, y (m), heading (deg)
goal: [7.5, 0.0]
goal_tolerance: 0.3
timeout_s: 60
wait_s: 2.0
robot: {radius: 0.3, height: 1.2}
camera: {height: 1.1, pitch_deg: 15, width: 128, height_px: 80, rate: 10}
