# expect: modle | did you mean 'model'
extends: ../good/toy.yaml
modle: {plugin: x}  # <--
