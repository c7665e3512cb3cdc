# expect: derived.heading.plugin | did you mean 'toy.heading'
extends: ../good/toy.yaml
derived:
  heading:
    plugin: toy.headin  # <--
