# expect: regimes.rough.excitation.duration_s | greater than 0
extends: ../good/toy.yaml
regimes:
  rough:
    excitation:
      duration_s: -1.0  # <--
