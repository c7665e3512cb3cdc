# expect: regimes.rough.backend.dampng | did you mean 'damping'
extends: ../good/toy.yaml
regimes:
  rough:
    backend:
      dampng: 3.0  # <--
