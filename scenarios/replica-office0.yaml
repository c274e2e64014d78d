# Replica office0 (a real scan, z up, floor found at z = -1.13): from the open floor by the
# south wall, north between the furniture, round the cabinet corner to the far end of the
# free strip along x = 1.1. The scan is cluttered, so the robot is a small one.
name: replica-office0
scene: ../../shared/data/replica-office0/mesh.ply
up: z
start: [-0.2, -2.0, 30.0]
goal: [1.2, -0.3]
goal_tolerance: 0.2
timeout_s: 40
wait_s: 2.0
robot: {radius: 0.2, height: 0.7}
camera: {height: 0.6, pitch_deg: 15, width: 128, height_px: 80, rate: 10}
