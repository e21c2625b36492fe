# configs/sepn_sensor.yaml's recipe on a schedule short enough for one session; the 60x80
# twin of sepn_sensor_120x160.yaml (beside it): the same short schedule on the same motions
# (the first six shards of diagrams/sim.yaml's recording), the input at 60x80.
# Privileged labels at training time: link poses (link_pose_weight).
base: ../../../configs/sepn_sensor.yaml
iterations: 3000
lr_milestones: [2000, 2600]
select_from: 1500             # half the run, as configs/sepn_sensor.yaml
data_cache: false              # as its recorded runs read the pairs (the same batches; the record's times)
num_workers: 0                 # as its recorded runs (two or more sharing the two cores)
