# expect: backend.plugin | did you mean 'toy.cart'
extends: ../good/toy.yaml
backend:
  plugin: toy.kart  # <--
