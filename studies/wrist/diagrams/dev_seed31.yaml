# The wrist study's development recording, over diagrams/sim.yaml: the same station and
# motion generator with another seed (shards seeded by (31, i), no model trained on them),
# clean only. studies/wrist/link_errors.py measures each link's pose error on it.
base: ../../../diagrams/sim.yaml
recording:
  seed: 31
  noisy_copy: false
