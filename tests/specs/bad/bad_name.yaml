# expect: name | should match pattern
extends: ../good/toy.yaml
name: my spec  # <--
