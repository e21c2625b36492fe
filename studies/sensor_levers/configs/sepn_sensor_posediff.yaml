# configs/sepn_sensor.yaml plus the pose-difference loss (issue 17's lever): the change of
# pose channels 1..7 between a pair's frames tied to the links' true change
# (losses.pose_difference_loss; privileged link poses, a training aid).
base: ../../../configs/sepn_sensor.yaml
pose_difference_weight: 100.0        # ~1 at the start: true pair differences are ~0.1 link lengths
data_cache: false              # as its recorded runs read the pairs (the same batches; the record's times)
num_workers: 0                 # as its recorded runs (two or more sharing the two cores)
