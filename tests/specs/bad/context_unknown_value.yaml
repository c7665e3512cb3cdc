# expect: regimes.rough.context.surface | did you mean 'slick'
extends: ../good/toy.yaml
regimes:
  rough:
    context:
      surface: slik  # <--
