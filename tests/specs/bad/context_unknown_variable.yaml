# expect: regimes.rough.context.surfce | did you mean 'surface'
extends: ../good/toy.yaml
regimes:
  rough:
    context:
      surfce: slick  # <--
