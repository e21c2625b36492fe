# Lever: no fold in the pose space (losses.link_metric_loss, privileged link poses): any
# two frames of a batch keep their relative rotations at least 0.8 times as far apart as the
# true ones. finetune.yaml plus the metric hinge.
base: finetune.yaml
link_metric_weight: 100.0
link_metric_share: 0.8
