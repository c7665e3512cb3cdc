# expect: collection.episodes.smooth | greater than 0
extends: ../good/toy.yaml
collection:
  episodes:
    smooth: 0  # <--
