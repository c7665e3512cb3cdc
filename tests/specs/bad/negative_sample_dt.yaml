# expect: sample_dt | greater than 0
extends: ../good/toy.yaml
sample_dt: -0.01  # <--
