# The servoing tasks: start and goal right-arm joint positions (rad, s0..w2).
# Made by `python -m sepn_drake.experiments.tasks --config diagrams/push.yaml --out
# diagrams/tasks_push_arm.yaml` (seed below): the standard family (every joint differs by
# 20-40 degrees, both ends inside the data distribution and in view) drawn in the object
# scene, where the arm must also clear the table and the box (at its default pose) on the
# straight line from start to goal: the arm's tasks with and without the object alike.
seed: 2018
mean_error_deg: 29.2
tasks:
- name: task0
  start: [0.4524, -0.1904, 0.343, 0.8929, 0.4278, 0.9393, -0.3064]
  goal: [1.0824, -0.5414, -0.1659, 1.2727, -0.2127, 0.3818, -0.959]
  keepout: []
- name: task1
  start: [1.0908, -0.1615, -0.2808, 0.9404, 0.7459, -0.091, -1.0861]
  goal: [0.4608, -0.5448, 0.2756, 1.3323, 0.0922, 0.3119, -0.6051]
  keepout: []
- name: task2
  start: [0.4137, -0.1938, -0.4464, 1.5042, -0.7723, -0.0228, -0.1856]
  goal: [1.0437, -0.5855, 0.2505, 0.8628, -0.2059, 0.4881, -0.6511]
  keepout: []
- name: task3
  start: [0.5, -0.6039, -0.1659, 1.5998, 0.7388, 0.6406, 0.9448]
  goal: [1.0615, -0.1026, 0.3608, 0.9338, 0.3013, -0.0269, 0.3843]
  keepout: []
- name: task4
  start: [0.4286, -0.2507, -0.4592, 0.9172, 0.0353, 0.6313, 0.0984]
  goal: [1.006, -0.6347, -0.002, 1.4144, 0.5761, -0.0533, 0.691]
  keepout: []
- name: task5
  start: [0.8905, -0.632, 0.0538, 1.5061, 0.5683, 0.1312, 0.2166]
  goal: [0.5208, -0.1714, -0.4215, 0.9243, 0.2096, 0.6864, -0.1712]
  keepout: []
- name: task6
  start: [1.0462, -0.067, 0.3081, 0.8713, 0.1885, -0.0962, -0.3897]
  goal: [0.4919, -0.4538, -0.3043, 1.2756, -0.172, 0.2985, -0.8082]
  keepout: []
- name: task7
  start: [0.4833, -0.5861, 0.131, 1.5456, -0.15, -0.0677, 0.1262]
  goal: [1.0127, -0.1781, -0.494, 0.8592, 0.2965, 0.3947, -0.3196]
  keepout: []
- name: task8
  start: [1.0591, -0.6161, -0.3367, 1.3985, 0.0079, 0.7205, 0.2053]
  goal: [0.4291, -0.1468, 0.296, 0.8541, 0.3591, 0.0731, -0.4337]
  keepout: []
- name: task9
  start: [1.0994, -0.6266, 0.4502, 1.5245, 0.3503, 0.3898, -0.2726]
  goal: [0.6049, -0.242, 0.0229, 0.8957, -0.3208, 1.0021, -0.6496]
  keepout: []
- name: task10
  start: [0.5873, -0.6086, -0.0789, 1.0213, 0.011, 0.9691, -0.9948]
  goal: [0.9705, -0.2499, 0.4839, 1.4623, 0.4209, 0.4625, -0.6205]
  keepout: []
