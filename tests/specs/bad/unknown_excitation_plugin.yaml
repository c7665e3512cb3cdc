# expect: collection.excitation.plugin | did you mean 'toy.steps'
extends: ../good/toy.yaml
collection:
  excitation:
    plugin: toy.step  # <--
