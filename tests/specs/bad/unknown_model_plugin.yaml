# expect: model.plugin | unknown model plugin 'no_such_model'
extends: ../good/toy.yaml
model:
  plugin: no_such_model  # <--
