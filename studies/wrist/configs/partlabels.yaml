# Lever: part labels on the sensor's data (losses.mask_label_loss, privileged part
# labels): finetune.yaml plus the masks' cross-entropy against the true parts.
base: finetune.yaml
mask_label_weight: 1.0
