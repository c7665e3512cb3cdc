# expect: collection.episodes.rocky | unknown regime 'rocky'
extends: ../good/toy.yaml
collection:
  episodes:
    rocky: 3  # <--
