# Lever (stronger): relative.yaml's grounding of each joint's rotation once
# (losses.relative_link_loss, privileged link poses) at ten times the weight.
base: relative.yaml
link_relative_weight: 100.0
