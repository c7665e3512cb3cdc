# expect: selection.horizons_s[1] | '-.Inf' is not a finite number
extends: ../good/toy.yaml
selection:
  horizons_s: [1.0, -.Inf]  # <--
