# expect: regimes.rough.backend.damping | '1.0e+400' is not a finite number
extends: ../good/toy.yaml
regimes:
  rough:
    backend:
      damping: 1.0e+400  # <--
