# expect: training.explicit_weights.vx | unknown state channel 'vx'
extends: ../good/toy.yaml
training:
  explicit_weights:
    vx: 2.0  # <--
