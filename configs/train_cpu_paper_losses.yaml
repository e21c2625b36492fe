# The first CPU recipe (the paper's losses, a centroid grounding, gamma = 1000), kept as
# the ablation beside configs/train_cpu.yaml: its model could not see the wrist and
# servoed 0 of 11 tasks (docs/results.md). 40k iterations, about an hour here.
# Loaded into sepn_drake.training.TrainConfig; scripts/train.py --model sets model.kind.
# Departures from the paper's recipe follow ../shared/notes/cpu-probe.md: the paper's
# gamma = 10 with a short run collapsed the pose space to constants; gamma = 1000, a
# larger learning rate with step decay and a centroid grounding loss did not.
model:
  channels: narrow
  num_parts: 8
  height: 60
  width: 80
  masks: power
iterations: 40000
batch_size: 16
learning_rate: 0.001
weight_decay: 0.0001
lr_milestones: [28000, 36000]
lr_decay: 0.3
consistency_weight: 1000.0
# Ties each pose's translation to its mask's centroid (beyond the paper; the probe's
# variant with it kept the pose space from collapsing and segmented slightly better).
grounding_weight: 10.0
frame_step: 2
num_workers: 1
val_every: 2000
val_batches: 20
checkpoint_every: 1000
log_every: 50
seed: 0
# bf16 autocast for the convolutions + channels-last: faster on CPUs with AMX/avx512_bf16
# (set fp32 / false elsewhere). Heads, SE(3) maths and losses stay in fp32.
precision: bf16
channels_last: true
# One torch thread: on this shared 2-core machine two OpenMP threads competing with other
# processes ran a step ~9x slower (2.7 s vs 0.3 s at load 5); raise it on a quiet machine.
threads: 1
device: auto
