# Table I on the final data (issue 19), over configs/train_cpu.yaml: the sensor's
# recording (diagrams/sim.yaml: 240x320 area-resized to 60x80, all 120k frames), every one
# of the six models with the same recipe and budget. Half the training pairs read the
# recording's noisy copy, as the sensor SE3-Pose-Net does (configs/sepn_sensor.yaml), so
# the noisy column measures a model that has seen the sensor's noise. best.pt: the lowest
# validation loss, for every model alike. The models were trained with num_workers: 0 and
# without the frame cache (two runs sharing the two cores): the same batches, slower.
base: train_cpu.yaml
iterations: 10000
lr_milestones: [7000, 8800]
depth_noise_fraction: 0.5
