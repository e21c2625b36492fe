# The SE3-Nets' stability lever (issue 19), over configs/table1_sensor.yaml's recipe: the
# gradient's global norm clipped to 1.0, about twice its typical norm (0.3-0.6, nearly all
# in the delta head). Run as a same-seed twin of the Table I SE3-Net to 6000 iterations
# (--iterations 6000), past where the unclipped run's loss spiked (about 5000).
base: ../../../configs/table1_sensor.yaml
grad_clip: 1.0
data_cache: false              # as its recorded runs read the pairs (the same batches; the record's times)
num_workers: 0                 # as its recorded runs (two or more sharing the two cores)
