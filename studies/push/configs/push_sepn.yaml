# The depth-only SE3-Pose-Net of the object scene (issue 34), over configs/train_cpu.yaml:
# one more pose, the box's (num_parts 9: background, 7 links, the object). Started from the
# shipped arm model of Table I (its weights; the object's mask channel and pose outputs
# start untrained: run_state.load_grown_parts). Privileged labels at training time: the
# links' and the box's true poses (link_pose_weight: pose channels 1..8). Half the
# training pairs read the recording's noisy copy, as the arm's sensor models.
base: ../../../configs/train_cpu.yaml
model:
  num_parts: 9
iterations: 5000
learning_rate: 0.0005
lr_milestones: [3300, 4300]
depth_noise_fraction: 0.5
init_from: models/checkpoints/table1_sensor/sepn.pt
