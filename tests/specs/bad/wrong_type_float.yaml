# expect: sample_dt | valid number
extends: ../good/toy.yaml
sample_dt: fast  # <--
