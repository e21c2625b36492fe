# The depth-only SE3-Pose-Net on the real-sensor camera (issue 17), over
# configs/train_cpu.yaml: data recorded at 240x320 and area-resized to 60x80
# (diagrams/sim.yaml), half the training pairs read the recording's noisy copy (noise drawn
# per sensor pixel, then resized) with a camera jitter, and best.pt is the validation with
# the finest pose resolution near the goals of a development task set (never the 11), not
# the lowest loss. Privileged labels at training time: link poses (link_pose_weight).
# 12k iterations (the base's 16k did not fit a session beside a second run). Its model was
# trained with num_workers: 0 and without the frame cache (two runs sharing the two
# cores): the same batches, slower.
base: train_cpu.yaml
iterations: 12000
lr_milestones: [8000, 10500]
depth_noise_fraction: 0.5
select_by: pose_resolution
select_from: 6000             # half the run: an early encoder resolves locally, not globally
