# The servoing tasks: start and goal right-arm joint positions (rad, s0..w2).
# Made by `python -m sepn_drake.experiments.tasks --family far` (seed below); far tasks: on every joint
# start and goal on opposite sides of the data box's centre, 35-90% of the way to its edge, in view.
seed: 8
mean_error_deg: 41.28
tasks:
- name: task0
  start: [1.04, -0.4978, -0.2954, 1.5498, -0.3271, 0.1319, 0.5793]
  goal: [0.578, -0.1419, 0.2283, 0.9411, 0.4661, 0.7945, -0.81]
  keepout: []
- name: task1
  start: [0.9014, -0.494, 0.2533, 1.1383, 0.3599, 0.1598, 0.6796]
  goal: [0.5088, -0.0904, -0.342, 1.5127, -0.339, 0.8187, -0.4834]
  keepout: []
- name: task2
  start: [0.6175, -0.6065, 0.373, 0.8978, 0.3323, 0.8338, 0.7515]
  goal: [1.0163, -0.1176, -0.2987, 1.5258, -0.4776, 0.1217, -0.7929]
  keepout: []
- name: task3
  start: [0.8899, -0.5401, 0.3012, 1.4909, -0.3929, 0.7314, 0.6657]
  goal: [0.5498, -0.0834, -0.1942, 0.9654, 0.4203, 0.197, -1.0083]
  keepout: []
- name: task4
  start: [0.5985, -0.1421, 0.2687, 1.4996, 0.4902, 1.0292, 0.9081]
  goal: [0.9324, -0.4815, -0.3901, 0.9013, -0.5504, 0.2053, -0.7166]
  keepout: []
- name: task5
  start: [0.8902, -0.07, 0.2812, 1.5033, -0.6404, 0.9457, -0.9536]
  goal: [0.51, -0.5568, -0.3638, 1.0797, 0.5263, 0.0021, 0.6641]
  keepout: []
