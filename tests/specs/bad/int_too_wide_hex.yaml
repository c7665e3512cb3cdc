# expect: collection.seed | is an integer wider than the limit of 64 bits
extends: ../good/toy.yaml
collection:
  seed: 0x10000000000000000  # <--
