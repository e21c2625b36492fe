# The SE3-Net + JA's stability lever (issue 19), over configs/table1_sensor.yaml's recipe:
# the gradient's global norm clipped to 1.0, about twice its norm after the first few
# hundred iterations of the unclipped run (0.25-0.6, nearly all in the delta head).
grad_clip: 1.0
iterations: 10000
lr_milestones: [7000, 8800]
depth_noise_fraction: 0.5
num_workers: 0
