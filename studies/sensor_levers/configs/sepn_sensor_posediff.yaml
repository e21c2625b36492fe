# configs/sepn_sensor.yaml plus the pose-difference loss (issue 17's lever): the change of
# pose channels 1..7 between a pair's frames tied to the links' true change
# (losses.pose_difference_loss; privileged link poses, a training aid).
iterations: 12000
lr_milestones: [8000, 10500]
depth_noise_fraction: 0.5
select_by: pose_resolution
select_from: 6000
num_workers: 0
pose_difference_weight: 100.0        # ~1 at the start: true pair differences are ~0.1 link lengths
