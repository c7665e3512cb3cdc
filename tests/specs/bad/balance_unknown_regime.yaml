# expect: selection.balance.smoth | did you mean 'smooth'
extends: ../good/toy.yaml
selection:
  balance:
    smoth: 0.5  # <--
    rough: 0.5
