# Replica office0 (a real scan, z up, floor found at z = -1.13): from the open floor by the
# south wall, round the corner of the furniture (the straight line cuts it) into the strip between
# it and the cabinets. The scan is cluttered, so the robot is a small one, lower than the
# top of the table and sofa block (about 0.75 m above the floor), its camera at 0.6 m.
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
