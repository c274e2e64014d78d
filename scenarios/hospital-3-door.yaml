# Hospital scenario 3: from the ward back into the corridor, through the doorway past its corner.
name: hospital-3-door
scene: hospital
start: [7.5, -1.0, 180.0]
goal: [-4.0, 0.0]
goal_tolerance: 0.3
timeout_s: 60
wait_s: 2.0
robot: {radius: 0.3, height: 1.2}
camera: {height: 1.1, pitch_deg: 15, width: 128, height_px: 80, rate: 10}
