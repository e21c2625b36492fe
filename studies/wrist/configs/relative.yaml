# Lever: each joint's rotation counted once (losses.relative_link_loss, privileged link
# poses): finetune.yaml plus the relative-rotation grounding.
base: finetune.yaml
link_relative_weight: 10.0
