# expect: on | unknown key 'on'
extends: ../good/toy.yaml
on: 1  # <--
