# expect: sample_dt | '.nan' is not a finite number
extends: ../good/toy.yaml
sample_dt: .nan  # <--
